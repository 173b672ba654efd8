//! The learned methods in `bench`: a cell (task, method, size, demos, seed) and its
//! folder, training it from the demos, and rolling its policy out over many
//! episodes at once, one batched network call per planning step.

use anyhow::{Context, Result, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use policy::checkpoint;
use policy::config::{Method, RunConfig, Size};
use policy::data::{Demos, ObsBatch};
use policy::policy::{DiffusionPolicy, Policy};
use policy::train::Trainer;
use rayon::prelude::*;
use scripted_demos::dataset::{self, DemoConfig};
use scripted_demos::zarr::Data;
use serde_json::json;
use sim::arm_row;
use sim::se3::Pose;
use sim::world::ArmCommand;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tasks::{Episode, Observation, Rollout, Setting, make};

/// Where `bench train` writes and `bench eval` looks, unless told otherwise.
pub const DEFAULT_RUNS_DIR: &str = "runs";

/// One cell of the benchmark grid, as the CLI names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cell {
    pub task: String,
    pub method: Method,
    pub size: Size,
    pub demos: usize,
    /// Seeds the training (initialisation, minibatches) and the evaluation episodes.
    pub seed: u64,
}

impl Cell {
    /// `<runs>/<task>/<method>_<size>/n<demos>_s<seed>`.
    pub fn run_dir(&self, runs: &Path) -> PathBuf {
        runs.join(&self.task)
            .join(format!("{}_{}", self.method, self.size))
            .join(format!("n{}_s{}", self.demos, self.seed))
    }
}

/// What `bench train` reads, besides the cell.
pub struct TrainOptions {
    pub steps: Option<usize>,
    pub device: tch::Device,
    /// The dataset; by default the cell's T demos, built under `data_dir` if missing.
    pub dataset: Option<PathBuf>,
    pub data_dir: PathBuf,
    pub demo_seed: u64,
    pub run_dir: PathBuf,
}

/// The demonstrations of a dataset as the policy crate's tensors, checked to be of `task`.
pub fn load_demos(dir: &Path, task: &str) -> Result<Demos> {
    let ds = dataset::read(dir)?;
    if ds.task != task {
        bail!("{}: a dataset of {}, not of {task}", dir.display(), ds.task);
    }
    let f32s = |name: &str, d: Data| match d {
        Data::F32(v) => Ok(v),
        _ => bail!("{}: {name} is not float32", dir.display()),
    };
    let points = ds.point_cloud.shape[1];
    let dim = ds.state.shape[1];
    Ok(Demos::new(
        dir,
        f32s("data/point_cloud", ds.point_cloud.data)?,
        points,
        f32s("data/state", ds.state.data)?,
        f32s("data/action", ds.action.data)?,
        dim,
        ds.episode_ends,
    )?)
}

/// Trains `cell` to the end of its schedule, resuming from its last checkpoint,
/// showing progress on `bar` (its messages print above it); returns the run folder.
pub fn train(cell: &Cell, opts: &TrainOptions, bar: &ProgressBar) -> Result<PathBuf> {
    let say = |msg: String| bar.suspend(|| eprintln!("{msg}"));
    let mut run = RunConfig::preset(cell.method, cell.size);
    if let Some(steps) = opts.steps {
        run.train.steps = steps;
    }
    let dataset_dir = match &opts.dataset {
        Some(d) => d.clone(),
        None => {
            let cfg =
                DemoConfig { task: cell.task.clone(), setting: Setting::T, count: cell.demos, seed: opts.demo_seed };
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
    let demos = load_demos(&dataset_dir, &cell.task)?;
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
        let t = Trainer::resume(dir, run, demos, opts.device)?;
        let json = found.join("checkpoint.json");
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
        t
    } else {
        let provenance = json!({
            "task": cell.task,
            "demos": cell.demos,
            "dataset": dataset_dir.display().to_string(),
            "git_revision": env!("EQUIBENCH_GIT_REVISION"),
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
    bar.set_prefix(format!("train {} {} n{} s{}", cell.task, cell.method, cell.demos, cell.seed));
    let start = Instant::now();
    let first = trainer.step_count();
    while !trainer.done() {
        let loss = trainer.step()?;
        bar.set_position(trainer.step_count() as u64);
        bar.set_message(format!("{loss:.4}"));
        if trainer.checkpoint_due() {
            trainer.save(dir)?;
        }
    }
    // A schedule of zero steps still leaves a (freshly initialised) policy to evaluate.
    if checkpoint::find(dir).is_none() {
        trainer.save(dir)?;
    }
    let done = trainer.step_count() - first;
    let secs = start.elapsed().as_secs_f64();
    let last = trainer.meta.losses.last().map(|l| l.1).unwrap_or(f64::NAN);
    if done > 0 {
        say(format!(
            "trained {} {} n{} s{}: {done} steps in {secs:.1} s ({:.2} steps/s), last mean loss {last:.5}",
            cell.task,
            cell.method,
            cell.demos,
            cell.seed,
            done as f64 / secs
        ));
    } else {
        say(format!("already trained ({total} steps): {}", dir.display()));
    }
    Ok(dir.clone())
}

/// Loads the cell's policy from `dir` (EMA weights, sampling noise from the cell's
/// evaluation stream), checking that the checkpoint is of the cell's task, method and size.
pub fn load_policy(cell: &Cell, dir: &Path, device: tch::Device) -> Result<DiffusionPolicy> {
    let rng = sim::seeds::stream(cell.seed, sim::seeds::Purpose::Evaluation);
    let p = DiffusionPolicy::load(dir, device, rng)?;
    let json = checkpoint::find(dir).unwrap_or_else(|| checkpoint::current(dir)).join("checkpoint.json");
    let run = &p.meta.run;
    if run.method != cell.method || run.size != cell.size {
        bail!(
            "{}: a checkpoint of {} ({}), not of {} ({})",
            json.display(),
            run.method,
            run.size,
            cell.method,
            cell.size
        );
    }
    let task = p.meta.provenance["task"].as_str().unwrap_or("");
    if task != cell.task {
        bail!("{}: a checkpoint of {task}, not of {}", json.display(), cell.task);
    }
    Ok(p)
}

/// One frame of an episode's observation history.
struct Frame {
    cloud: Vec<f32>,
    state: Vec<f32>,
}

fn frame(obs: &Observation) -> Frame {
    Frame { cloud: obs.cloud.iter().flatten().copied().collect(), state: dataset::state_vector(obs) }
}

/// Sees batched rollouts step by step (the recordings of `bench viz`).
pub trait RolloutObserver {
    /// Episode `i` before its control step `episode.steps`, with the observation
    /// captured for that step (only steps a coming plan reads have one).
    fn before_step(&mut self, i: usize, episode: &Episode, observation: Option<&Observation>);
    /// Episode `i` planned at this step: its whole chunk `[Tp][D]` and the chunks
    /// the sampler passed through `[S][Tp][D]` (see [`policy::policy::Plan`]).
    fn planned(&mut self, i: usize, episode: &Episode, chunk: &[Vec<f32>], path: &[Vec<Vec<f32>>]);
    /// Episode `i` has ended.
    fn finished(&mut self, i: usize, episode: &Episode);
}

/// Rows `[B, T, D]` → per batch element, T rows of D.
fn rows_per_episode(t: &tch::Tensor) -> Vec<Vec<Vec<f32>>> {
    let s = t.size();
    let flat = Vec::<f32>::try_from(t.reshape([-1])).expect("f32 rows");
    flat.chunks((s[1] * s[2]) as usize).map(|e| e.chunks(s[2] as usize).map(<[f32]>::to_vec).collect()).collect()
}

/// Runs one episode per seed of `task` in `setting` under `policy`, all in
/// lockstep: episodes whose action queue is empty are planned for together.
/// Observations are captured only on the steps that a coming plan reads.
pub fn policy_rollouts(policy: &mut dyn Policy, task: &str, setting: Setting, seeds: &[u64]) -> Result<Vec<Rollout>> {
    rollouts_observed(policy, task, setting, seeds, None)
}

/// [`policy_rollouts`] shown to `observer`, which then also gets each plan's
/// chunk and denoising path ([`Policy::plan`]); without one nothing is copied.
pub fn rollouts_observed(
    policy: &mut dyn Policy,
    task: &str,
    setting: Setting,
    seeds: &[u64],
    mut observer: Option<&mut dyn RolloutObserver>,
) -> Result<Vec<Rollout>> {
    let h = policy.horizons();
    let mut episodes: Vec<Episode> =
        seeds.par_iter().map(|&s| Ok(Episode::new(make(task)?, setting, s))).collect::<Result<_>>()?;
    let n = episodes.len();
    let mut history: Vec<VecDeque<Frame>> = (0..n).map(|_| VecDeque::new()).collect();
    let mut queue: Vec<VecDeque<Vec<f32>>> = (0..n).map(|_| VecDeque::new()).collect();
    let mut trajectories: Vec<Vec<Vec<Pose>>> =
        episodes.iter().map(|e| vec![e.world().arms.iter().map(|a| a.pose).collect()]).collect();
    loop {
        let active: Vec<usize> = (0..n).filter(|&i| episodes[i].outcome().is_none()).collect();
        if active.is_empty() {
            break;
        }
        // Observe where the next plan (when the queue runs dry) will read this frame.
        let observations: Vec<(usize, Observation)> = episodes
            .par_iter_mut()
            .enumerate()
            .filter(|(i, e)| e.outcome().is_none() && queue[*i].len() < h.obs())
            .map(|(i, e)| (i, e.observe()))
            .collect();
        if let Some(o) = observer.as_deref_mut() {
            for &i in &active {
                o.before_step(i, &episodes[i], observations.iter().find(|(j, _)| *j == i).map(|(_, obs)| obs));
            }
        }
        for (i, obs) in observations {
            let f = frame(&obs);
            let hist = &mut history[i];
            // The first frame stands in for the frames before the episode began, as in Diffusion Policy.
            if hist.is_empty() {
                for _ in 1..h.obs() {
                    hist.push_back(Frame { cloud: f.cloud.clone(), state: f.state.clone() });
                }
            }
            hist.push_back(f);
            while hist.len() > h.obs() {
                hist.pop_front();
            }
        }
        let plan: Vec<usize> = active.iter().copied().filter(|&i| queue[i].is_empty()).collect();
        if !plan.is_empty() {
            let (points, dim) = (history[plan[0]][0].cloud.len() / 6, history[plan[0]][0].state.len());
            let cloud: Vec<f32> =
                plan.iter().flat_map(|&i| history[i].iter().flat_map(|f| f.cloud.iter().copied())).collect();
            let state: Vec<f32> =
                plan.iter().flat_map(|&i| history[i].iter().flat_map(|f| f.state.iter().copied())).collect();
            let (b, to) = (plan.len() as i64, h.obs() as i64);
            let obs = ObsBatch {
                cloud: tch::Tensor::from_slice(&cloud).reshape([b, to, points as i64, 6]),
                state: tch::Tensor::from_slice(&state).reshape([b, to, dim as i64]),
            };
            let actions = match observer.as_deref_mut() {
                None => policy.act(&obs),
                Some(o) => {
                    let p = policy.plan(&obs);
                    let chunks = rows_per_episode(&p.chunk);
                    let steps: Vec<_> = p.path.iter().map(rows_per_episode).collect();
                    for (k, &i) in plan.iter().enumerate() {
                        let path: Vec<Vec<Vec<f32>>> = steps.iter().map(|s| s[k].clone()).collect();
                        o.planned(i, &episodes[i], &chunks[k], &path);
                    }
                    p.actions
                }
            }; // [B, Ta, D]
            let rows = Vec::<f32>::try_from(actions.reshape([-1])).expect("f32 actions");
            let per_plan = h.exec() * dim;
            for (k, &i) in plan.iter().enumerate() {
                queue[i].extend(rows[k * per_plan..(k + 1) * per_plan].chunks(dim).map(|r| r.to_vec()));
            }
        }
        let actions: Vec<Option<Vec<f32>>> =
            (0..n).map(|i| if episodes[i].outcome().is_none() { queue[i].pop_front() } else { None }).collect();
        episodes.par_iter_mut().zip(actions).for_each(|(e, a)| {
            if let Some(a) = a {
                let arms = &e.world().arms;
                let commands: Vec<ArmCommand> =
                    arm_row::arms(&a).zip(arms).map(|(row, arm)| arm_row::decode(row, &arm.pose)).collect();
                e.step(&commands);
            }
        });
        for &i in &active {
            trajectories[i].push(episodes[i].world().arms.iter().map(|a| a.pose).collect());
            if let Some(o) = observer.as_deref_mut()
                && episodes[i].outcome().is_some()
            {
                o.finished(i, &episodes[i]);
            }
        }
    }
    Ok(episodes
        .into_iter()
        .zip(trajectories)
        .map(|(e, ee_trajectory)| Rollout {
            outcome: e.outcome().expect("ended"),
            steps: e.steps,
            progress: e.task.progress(),
            ee_trajectory,
            slips: e.slips,
        })
        .collect())
}
