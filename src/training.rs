//! Training a cell's method from its demos (building the dataset when missing,
//! resuming from the last checkpoint, a progress bar), and loading its policy back.

use crate::cell::Cell;
use crate::demos::load_demos;
use anyhow::{Context, Result, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use policy::checkpoint;
use policy::config::Method;
use policy::policy::DiffusionPolicy;
use policy::train::Trainer;
use scripted_demos::dataset::{self, DemoConfig};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tasks::Setting;

/// Where `bench train` writes and `bench eval` looks, unless told otherwise.
pub const DEFAULT_RUNS_DIR: &str = "runs";

/// What `bench train` reads, besides the cell.
pub struct TrainOptions {
    pub steps: Option<usize>,
    /// Whether a checkpoint scheduled for fewer steps may be trained on to `steps`
    /// (`bench train`). The grid says no: a schedule extended after its cosine decay
    /// is not the cell's schedule run from the start.
    pub extend: bool,
    /// Points of each cloud the network reads, instead of the preset's.
    pub points: Option<usize>,
    pub device: tch::Device,
    /// The dataset; by default the cell's T demos, built under `data_dir` if missing.
    pub dataset: Option<PathBuf>,
    pub data_dir: PathBuf,
    pub demo_seed: u64,
    pub run_dir: PathBuf,
}

/// The key in a checkpoint's provenance of the seconds its optimisation steps took,
/// summed over every process that trained the run up to that checkpoint (steps done
/// after the last checkpoint of a killed process are done again and counted once).
/// Absent where a run began before the field was recorded.
pub const TRAIN_SECONDS: &str = "train_seconds";

/// The key in a checkpoint's provenance of the git revisions of the builds that
/// resumed the run, other than its `git_revision` (the build that began it), in the
/// order they first did; absent while only that build trained it.
pub const RESUMED_BY: &str = "resumed_by";

/// Names `revision` in `provenance`'s [`RESUMED_BY`] unless it began the run or is named.
fn record_resumer(provenance: &mut serde_json::Value, revision: &str) {
    let Some(fields) = provenance.as_object_mut() else { return };
    if fields.get("git_revision").and_then(|r| r.as_str()) == Some(revision) {
        return;
    }
    let list = fields.entry(RESUMED_BY).or_insert_with(|| json!([]));
    if let Some(list) = list.as_array_mut().filter(|l| !l.iter().any(|r| r.as_str() == Some(revision))) {
        list.push(json!(revision));
    }
}

/// A trained run: its folder, where its checkpoint records it [`TRAIN_SECONDS`], and
/// the builds that trained it (its `git_revision`, then [`RESUMED_BY`]).
pub struct Trained {
    pub dir: PathBuf,
    pub seconds: Option<f64>,
    pub builds: Vec<String>,
}

/// Trains `cell` to the end of its schedule, resuming from its last checkpoint,
/// showing progress on `bar` (its messages print above it).
pub fn train(cell: &Cell<Method>, opts: &TrainOptions, bar: &ProgressBar) -> Result<Trained> {
    let say = |msg: String| bar.suspend(|| eprintln!("{msg}"));
    let mut run = cell.run_config();
    if let Some(steps) = opts.steps {
        run.train.steps = steps;
    }
    if let Some(points) = opts.points {
        let cloud = cell.task.make().spec().cloud_points;
        ensure!(points <= cloud, "--points {points}: {}'s clouds hold {cloud} points", cell.task);
        run.model.set_points(points);
    }
    let dataset_dir = match &opts.dataset {
        Some(d) => d.clone(),
        None => {
            let cfg = DemoConfig { task: cell.task, setting: Setting::T, count: cell.demos, seed: opts.demo_seed };
            let start = Instant::now();
            let (dir, reused) = dataset::build(&cfg, &opts.data_dir)?;
            if !reused {
                say(format!(
                    "recorded {} {} demos in {:.1} s: {}",
                    cell.demos,
                    cell.task,
                    start.elapsed().as_secs_f64(),
                    dir.display()
                ));
            }
            dir
        }
    };
    let demos = load_demos(&dataset_dir, cell.task)?;
    ensure!(
        demos.episodes() == cell.demos,
        "{}: holds {} demos, the cell asks for {}",
        dataset_dir.display(),
        demos.episodes(),
        cell.demos
    );
    let dir = &opts.run_dir;
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the run folder", dir.display()))?;
    let mut trainer = if let Some(found) = checkpoint::find(dir) {
        let json = found.join("checkpoint.json");
        let scheduled = checkpoint::read_meta(&found)?.run.train.steps;
        ensure!(
            opts.extend || scheduled == run.train.steps,
            "{}: trained on a schedule of {scheduled} steps, the cell's is {} (a schedule extended after its decay is not the cell's; move the folder away to train it afresh)",
            json.display(),
            run.train.steps
        );
        let mut t = Trainer::resume(dir, run, demos, opts.device)?;
        let trained_on = t.meta.provenance["dataset"].as_str().unwrap_or("");
        ensure!(
            t.meta.seed == cell.seed && trained_on == dataset_dir.display().to_string(),
            "{}: trained with seed {} on {trained_on}, not seed {} on {} (train into another folder, or remove this one)",
            json.display(),
            t.meta.seed,
            cell.seed,
            dataset_dir.display()
        );
        say(format!("resuming {} at step {} of {}", dir.display(), t.step_count(), t.meta.run.train.steps));
        // A build that only loads a finished run trains none of it.
        if !t.done() {
            record_resumer(&mut t.meta.provenance, env!("EQUIBENCH_GIT_REVISION"));
        }
        t
    } else {
        let provenance = json!({
            "task": cell.task.as_str(),
            "demos": cell.demos,
            "dataset": dataset_dir.display().to_string(),
            "git_revision": env!("EQUIBENCH_GIT_REVISION"),
            TRAIN_SECONDS: 0.0,
        });
        Trainer::new(run, demos, cell.seed, opts.device, provenance)?
    };
    let total = trainer.meta.run.train.steps;
    bar.set_length(total as u64);
    bar.set_position(trainer.step_count() as u64);
    bar.reset_eta();
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} loss {msg} {per_sec} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("train {cell}"));
    let start = Instant::now();
    let first = trainer.step_count();
    let before = trainer.meta.provenance.get(TRAIN_SECONDS).and_then(|s| s.as_f64());
    let save = |trainer: &mut Trainer| {
        if let Some(before) = before {
            trainer.meta.provenance[TRAIN_SECONDS] = json!(before + start.elapsed().as_secs_f64());
        }
        trainer.save(dir)
    };
    while !trainer.done() {
        let loss = trainer.step()?;
        bar.set_position(trainer.step_count() as u64);
        bar.set_message(format!("{loss:.4}"));
        if trainer.checkpoint_due() {
            save(&mut trainer)?;
        }
    }
    // A schedule of zero steps still leaves a (freshly initialised) policy to evaluate.
    if checkpoint::find(dir).is_none() {
        save(&mut trainer)?;
    }
    let done = trainer.step_count() - first;
    let secs = start.elapsed().as_secs_f64();
    let last = trainer.meta.losses.last().map(|l| l.1).unwrap_or(f64::NAN);
    if done > 0 {
        say(format!(
            "trained {cell}: {done} steps in {secs:.1} s ({:.2} steps/s), last mean loss {last:.5}",
            done as f64 / secs
        ));
    } else {
        say(format!("already trained ({total} steps): {}", dir.display()));
    }
    let provenance = &trainer.meta.provenance;
    let seconds = provenance.get(TRAIN_SECONDS).and_then(|s| s.as_f64());
    let builds = std::iter::once(&provenance["git_revision"])
        .chain(provenance[RESUMED_BY].as_array().into_iter().flatten())
        .filter_map(|r| r.as_str().map(String::from))
        .collect();
    Ok(Trained { dir: dir.clone(), seconds, builds })
}

/// Loads the cell's policy from `dir` (EMA weights), checking that the checkpoint is
/// of the cell's task, method and size.
pub fn load_policy(cell: &Cell<Method>, dir: &Path, device: tch::Device) -> Result<DiffusionPolicy> {
    let p = DiffusionPolicy::load(dir, device)?;
    let json = checkpoint::find(dir).unwrap_or_else(|| checkpoint::current(dir)).join("checkpoint.json");
    let run = &p.meta.run;
    if run.method != cell.driver || run.size != cell.size {
        bail!(
            "{}: a checkpoint of {} ({}), not of {} ({})",
            json.display(),
            run.method,
            run.size,
            cell.driver,
            cell.size
        );
    }
    let task = p.meta.provenance["task"].as_str().unwrap_or("");
    if task != cell.task.as_str() {
        bail!("{}: a checkpoint of {task}, not of {}", json.display(), cell.task);
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_names_each_build_that_resumed_it_once_in_order() {
        let mut p = json!({"git_revision": "a"});
        record_resumer(&mut p, "a");
        assert_eq!(p, json!({"git_revision": "a"}), "the build that began it is not a resumer");
        for r in ["b", "c", "b", "a"] {
            record_resumer(&mut p, r);
        }
        assert_eq!(p[RESUMED_BY], json!(["b", "c"]));
    }
}
