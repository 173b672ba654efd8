//! Results of the benchmark grid, with nothing heavy attached: one JSON file per cell
//! (`cell`), their aggregation over seeds into table cells (`summary`), the paper's two
//! tables in Markdown, CSV and LaTeX with the paper's own numbers beside ours (`table`,
//! `paper`), the success-rate figure (`plot`), the paper's claims tested with bootstrap intervals (`claims`), the CI regression check against a
//! committed baseline (`check`) and which seeds a figure may come from (`protocol`).

pub mod cell;
pub mod check;
pub mod claims;
pub mod paper;
pub mod plot;
pub mod protocol;
pub mod reference;
pub mod stats;
pub mod summary;
pub mod table;

/// Writes `bytes` to `path` whole or not at all (a temporary file beside it, then a
/// rename), so a reader never sees half a file and a failed write keeps the old one.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}
