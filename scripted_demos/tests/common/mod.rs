//! What the soundness checks share.

/// Episodes of a soundness check: `full`, the count tasks/README.md's figures come
/// from, when `EQUIBENCH_FULL_CHECKS` is set (`EQUIBENCH_FULL_CHECKS=1 cargo test
/// -p scripted_demos`), and a fifth of it otherwise, so that the test command
/// stays within CI's time. Both run the same first seeds.
pub fn episodes(full: u64) -> u64 {
    if std::env::var_os("EQUIBENCH_FULL_CHECKS").is_some() { full } else { full / 5 }
}
