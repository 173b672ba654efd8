//! Build script of `policy` and `tests`: link libtorch (see `libtorch_link.rs`).

#[path = "libtorch_link.rs"]
mod libtorch_link;

fn main() {
    libtorch_link::emit();
}
