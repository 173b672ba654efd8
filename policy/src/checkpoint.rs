//! Checkpoints of a training run, in one folder:
//!
//! ```text
//! <run>/checkpoint/
//!   checkpoint.json        format, resolved RunConfig, normaliser, D, seed, step, losses, provenance
//!   model.safetensors      the trained weights
//!   ema.safetensors        the EMA weights (when the run keeps them; evaluation uses them)
//!   optimizer.safetensors  AdamW's moments, `m.<name>` and `v.<name>`
//! ```
//!
//! A checkpoint is written whole into `checkpoint.partial/` and then swapped in
//! (the previous one kept as `checkpoint.previous/` until the swap is done), so a
//! run killed at any point leaves a complete checkpoint behind.

use crate::config::RunConfig;
use crate::data::{Fitted, Normalizer};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use tch::Tensor;

/// Bumped whenever the checkpoint's layout or meaning changes. 3: the values fitted on
/// the data sit beside the normaliser (`fitted`), no longer inside the configuration.
pub const FORMAT_VERSION: u64 = 3;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    #[error("{path}: no checkpoint here (train first: `bench train` with the same cell arguments)")]
    Missing { path: PathBuf },
}

/// What `checkpoint.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    pub format_version: u64,
    pub run: RunConfig,
    pub normalizer: Normalizer,
    /// What the run fitted on its data besides the normaliser.
    pub fitted: Fitted,
    /// D, the width of a state or action row.
    pub dim: usize,
    pub seed: u64,
    /// Optimisation steps done.
    pub step: usize,
    /// Mean training loss per logged interval: `(last step of the interval, mean loss)`.
    pub losses: Vec<(usize, f64)>,
    /// Whatever the caller records: dataset, git revision, timings.
    pub provenance: serde_json::Value,
}

/// The named tensors of one checkpoint.
pub struct CheckpointTensors<'a> {
    pub model: &'a [(String, Tensor)],
    pub ema: Option<&'a [(String, Tensor)]>,
    pub optimizer: Vec<(String, Tensor)>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |error| CheckpointError::Io { path: path.to_owned(), error }
}

fn tch_err(path: &Path, e: tch::TchError) -> CheckpointError {
    CheckpointError::Invalid { path: path.to_owned(), what: e.to_string() }
}

/// The folder of the current checkpoint of `run_dir`.
pub fn current(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoint")
}

/// Writes a checkpoint of `run_dir` atomically (see the module doc).
pub fn save(run_dir: &Path, meta: &CheckpointMeta, tensors: &CheckpointTensors<'_>) -> Result<(), CheckpointError> {
    let partial = run_dir.join("checkpoint.partial");
    if partial.exists() {
        fs::remove_dir_all(&partial).map_err(io(&partial))?;
    }
    fs::create_dir_all(&partial).map_err(io(&partial))?;
    let write = |name: &str, named: &[(String, Tensor)]| {
        let path = partial.join(name);
        // On the CPU, so that a checkpoint of a GPU run loads anywhere.
        let cpu: Vec<(String, Tensor)> =
            named.iter().map(|(n, t)| (n.clone(), t.to_device(tch::Device::Cpu))).collect();
        Tensor::write_safetensors(&cpu, &path).map_err(|e| tch_err(&path, e))
    };
    write("model.safetensors", tensors.model)?;
    if let Some(ema) = tensors.ema {
        write("ema.safetensors", ema)?;
    }
    write("optimizer.safetensors", &tensors.optimizer)?;
    let json = partial.join("checkpoint.json");
    fs::write(&json, serde_json::to_string_pretty(meta).expect("serialisable")).map_err(io(&json))?;
    let cur = current(run_dir);
    let previous = run_dir.join("checkpoint.previous");
    if cur.exists() {
        if previous.exists() {
            fs::remove_dir_all(&previous).map_err(io(&previous))?;
        }
        fs::rename(&cur, &previous).map_err(io(&cur))?;
    }
    fs::rename(&partial, &cur).map_err(io(&cur))?;
    if previous.exists() {
        fs::remove_dir_all(&previous).map_err(io(&previous))?;
    }
    Ok(())
}

/// The folder holding `run_dir`'s last complete checkpoint, if any.
pub fn find(run_dir: &Path) -> Option<PathBuf> {
    [current(run_dir), run_dir.join("checkpoint.previous")].into_iter().find(|d| d.join("checkpoint.json").is_file())
}

/// Reads `checkpoint.json` of the checkpoint folder `dir`.
pub fn read_meta(dir: &Path) -> Result<CheckpointMeta, CheckpointError> {
    let path = dir.join("checkpoint.json");
    let text = fs::read_to_string(&path).map_err(io(&path))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| CheckpointError::Invalid { path: path.clone(), what: format!("not valid JSON: {e}") })?;
    if value["format_version"] != serde_json::json!(FORMAT_VERSION) {
        return Err(CheckpointError::Invalid {
            path,
            what: format!("format_version is {}, this build reads {FORMAT_VERSION}", value["format_version"]),
        });
    }
    let meta: CheckpointMeta = serde_json::from_value(value)
        .map_err(|e| CheckpointError::Invalid { path: path.clone(), what: e.to_string() })?;
    match meta.run.model.outdated() {
        Some(what) => Err(CheckpointError::Invalid { path, what }),
        None => Ok(meta),
    }
}

/// Copies the tensors of `file` into `into` (same names, same shapes, nothing
/// missing or extra), so a checkpoint of another method or size is an error
/// naming the file and the first tensor that differs, never a silent broadcast.
pub fn load_into(file: &Path, into: &[(String, Tensor)]) -> Result<(), CheckpointError> {
    let invalid = |what: String| CheckpointError::Invalid { path: file.to_owned(), what };
    if !file.is_file() {
        return Err(invalid("missing".into()));
    }
    let named: HashMap<String, Tensor> =
        Tensor::read_safetensors(file).map_err(|e| tch_err(file, e))?.into_iter().collect();
    if named.len() != into.len() {
        return Err(invalid(format!(
            "holds {} tensors, this configuration has {} (a checkpoint of another method or size?)",
            named.len(),
            into.len()
        )));
    }
    for (name, dst) in into {
        let src =
            named.get(name).ok_or_else(|| invalid(format!("has no tensor '{name}' (another method or size?)")))?;
        if src.size() != dst.size() {
            return Err(invalid(format!(
                "tensor '{name}' has shape {:?}, this configuration expects {:?}",
                src.size(),
                dst.size()
            )));
        }
        tch::no_grad(|| dst.shallow_clone().copy_(src));
    }
    Ok(())
}
