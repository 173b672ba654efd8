//! Demonstration datasets in the DP3 / Diffusion Policy zarr layout.
//!
//! ```text
//! <task>_<setting>_n<count>_s<seed>_<hash>.zarr/
//!   .zattrs                 format_version, task, setting, seeds, config_hash, layouts…
//!   data/point_cloud        [T, N, 6] f32   xyz (world, m) + rgb in [0, 1]
//!   data/state              [T, 10·arms] f32 per arm: position, 6-D rotation, gripper
//!   data/action             [T, 10·arms] f32 per arm: target position, 6-D rotation, gripper command
//!   data/expert_ee_pose     [T, 7·arms] f64 per arm: the pose reached, position + quaternion wxyz
//!   meta/episode_ends       [E] i64          cumulative step counts
//! ```
//!
//! `T` counts control steps over all episodes. The key — task, setting, count, seed
//! and a hash of the task's and expert's configuration — names the folder, so a
//! dataset is rebuilt only when its key changes; it is written to a `.partial-<pid>`
//! folder first and renamed when complete, so a killed run leaves no half dataset.

use crate::expert_for;
use crate::zarr::{self, Array, Data, ZarrError};
use rayon::prelude::*;
use serde_json::{Value, json};
use sim::arm_row;
use sim::se3::to_quaternion;
use sim::world::ArmCommand;
use std::path::{Path, PathBuf};
use tasks::{Controller, Episode, Observation, Outcome, Setting, TaskName, demo_seed, rollout_through_script};

/// Bumped whenever the layout or the meaning of a field changes.
pub const FORMAT_VERSION: u64 = 1;
/// Where `bench demos` writes unless told otherwise (relative to the working directory).
pub const DEFAULT_DATA_DIR: &str = "data/demos";
/// Rows per chunk along the time axis.
const CHUNK_ROWS: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    UnknownTask(#[from] tasks::UnknownTask),
    #[error(transparent)]
    Zarr(#[from] ZarrError),
    #[error("--count must be at least 1")]
    ZeroCount,
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    #[error("the expert failed {failed} of {tried} episodes of {task} ({setting}); first: seed {seed}: {outcome}")]
    ExpertFailing { task: String, setting: Setting, failed: usize, tried: usize, seed: u64, outcome: String },
}

/// What a dataset is made of.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DemoConfig {
    pub task: TaskName,
    pub setting: Setting,
    pub count: usize,
    pub seed: u64,
}

/// The state vector of an observation: one arm row (`sim::arm_row`) per arm.
pub fn state_vector(obs: &Observation) -> Vec<f32> {
    obs.ee_poses.iter().zip(&obs.grippers).flat_map(|(p, g)| arm_row::encode(p, *g)).collect()
}

/// The action vector of a step's commands: the arm row of each target.
pub fn action_vector(commands: &[ArmCommand]) -> Vec<f32> {
    commands.iter().flat_map(|c| arm_row::encode(&c.target, c.gripper)).collect()
}

/// FNV-1a, 64 bits: stable across runs, machines and Rust versions.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The hash of everything a dataset's content depends on besides its seeds: the
/// format, the simulator's physics revision, the task's specification (cameras and
/// its world's physics settings included), the sensor noise, the default physics
/// settings, the T/NP samplers, the crate's version (which stands for the experts'
/// and tasks' code) and the task's expert revision.
pub fn config_hash(task: TaskName) -> u64 {
    let t = task.make();
    let canonical = format!(
        "format={FORMAT_VERSION};physics={};version={};expert={};spec={:?};noise={};world={:?};t=({},{});np={}",
        sim::PHYSICS_REVISION,
        env!("CARGO_PKG_VERSION"),
        crate::experts::revision(task),
        t.spec(),
        tasks::task::DEPTH_NOISE,
        sim::world::WorldConfig::default(),
        tasks::frame::T_OFFSET,
        tasks::frame::T_YAW,
        tasks::frame::NP_OFFSET,
    );
    fnv1a(&canonical)
}

/// The dataset's folder under `root`.
pub fn dataset_dir(root: &Path, cfg: &DemoConfig) -> PathBuf {
    dir_for(root, cfg, config_hash(cfg.task))
}

fn dir_for(root: &Path, cfg: &DemoConfig, hash: u64) -> PathBuf {
    root.join(format!("{}_{}_n{}_s{}_{hash:016x}.zarr", cfg.task, cfg.setting, cfg.count, cfg.seed))
}

/// One recorded demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedEpisode {
    pub seed: u64,
    /// `[steps, N, 6]` flattened.
    pub clouds: Vec<f32>,
    /// `[steps, 10·arms]` flattened.
    pub states: Vec<f32>,
    pub actions: Vec<f32>,
    /// `[steps, 7·arms]` flattened: the pose reached after each step.
    pub reached: Vec<f64>,
    pub steps: usize,
}

/// Runs the expert on one episode, recording every step until the episode ends, or,
/// past a success, until the expert's script does (`tasks::rollout_through_script`);
/// `Err` carries the outcome of a failed demo, or of one already a success at reset.
pub fn record_episode(task: TaskName, setting: Setting, seed: u64) -> Result<RecordedEpisode, DatasetError> {
    record(Episode::new(task.make(), setting, seed), &mut *expert_for(task))
}

/// [`record_episode`] of an episode already reset, driven by `expert`.
pub fn record(mut episode: Episode, expert: &mut dyn Controller) -> Result<RecordedEpisode, DatasetError> {
    let (setting, seed) = (episode.setting, episode.seed);
    let mut rec = RecordedEpisode {
        seed,
        clouds: Vec::new(),
        states: Vec::new(),
        actions: Vec::new(),
        reached: Vec::new(),
        steps: 0,
    };
    let result = rollout_through_script(&mut episode, expert, true, |_, obs, commands| {
        let obs = obs.expect("observe = true");
        rec.clouds.extend(obs.cloud.iter().flatten());
        rec.states.extend(state_vector(obs));
        rec.actions.extend(action_vector(commands));
        rec.steps += 1;
    });
    for step in &result.ee_trajectory[1..] {
        for p in step {
            let t = p.translation.vector;
            rec.reached.extend([t.x, t.y, t.z]);
            rec.reached.extend(to_quaternion(&p.rotation));
        }
    }
    // An episode whose reset already meets the criterion shows nothing to imitate (and
    // an episode of no step is no episode of the dataset): it is rejected like a failure.
    let rejected = match result.outcome {
        Outcome::Success if rec.steps > 0 => return Ok(rec),
        Outcome::Success => "success at reset, before any step".to_owned(),
        other => format!("{other:?}"),
    };
    let task = episode.spec().name.to_owned();
    Err(DatasetError::ExpertFailing { task, setting, failed: 1, tried: 1, seed, outcome: rejected })
}

/// Builds the dataset of `cfg` under `root`, or finds it already built. Returns its
/// folder and whether it was reused. Demos whose expert episode fails are replaced
/// by the next seeds (recorded under `rejected_seeds`), up to as many again.
pub fn build(cfg: &DemoConfig, root: &Path) -> Result<(PathBuf, bool), DatasetError> {
    if cfg.count == 0 {
        return Err(DatasetError::ZeroCount);
    }
    let hash_value = config_hash(cfg.task);
    let dir = dir_for(root, cfg, hash_value);
    let hash = format!("{hash_value:016x}");
    // Fail on an unusable folder before minutes of recording, not after.
    std::fs::create_dir_all(root).map_err(|error| ZarrError::Io { path: root.to_owned(), error })?;
    if dir.exists() {
        let attrs = zarr::read_attrs(&dir)?;
        if attrs["config_hash"] == json!(hash) && attrs["format_version"] == json!(FORMAT_VERSION) {
            return Ok((dir, true));
        }
        return Err(DatasetError::Invalid {
            path: dir,
            what: "exists but is not the dataset its name promises; remove it to rebuild".into(),
        });
    }
    let mut accepted: Vec<RecordedEpisode> = Vec::new();
    let mut rejected: Vec<(u64, String)> = Vec::new();
    let mut next = 0;
    while accepted.len() < cfg.count {
        let want = cfg.count - accepted.len();
        if next + want > 2 * cfg.count {
            let (seed, outcome) = rejected.first().cloned().unwrap_or_default();
            return Err(DatasetError::ExpertFailing {
                task: cfg.task.to_string(),
                setting: cfg.setting,
                failed: rejected.len(),
                tried: next,
                seed,
                outcome,
            });
        }
        let batch: Vec<_> = (next..next + want)
            .into_par_iter()
            .map(|i| (demo_seed(cfg.seed, i), record_episode(cfg.task, cfg.setting, demo_seed(cfg.seed, i))))
            .collect();
        next += want;
        for (seed, r) in batch {
            match r {
                Ok(ep) => accepted.push(ep),
                Err(DatasetError::ExpertFailing { outcome, .. }) => rejected.push((seed, outcome)),
                Err(e) => return Err(e),
            }
        }
    }
    let spec = cfg.task.make().spec().clone();
    let attrs = json!({
        "format_version": FORMAT_VERSION,
        "task": cfg.task.as_str(),
        "setting": cfg.setting.as_str(),
        "count": cfg.count,
        "seed": cfg.seed,
        "episode_seeds": accepted.iter().map(|e| e.seed).collect::<Vec<_>>(),
        "rejected_seeds": rejected.iter().map(|(s, o)| json!({"seed": s, "outcome": o})).collect::<Vec<_>>(),
        "config_hash": hash,
        "arms": spec.arms,
        "cloud_points": spec.cloud_points,
        "control_hz": sim::world::CONTROL_HZ,
        "state_layout": "per arm: position xyz (m, world), rotation 6-D (R00 R10 R20 R01 R11 R21), gripper (1 closed, 0 open)",
        "action_layout": "per arm: target position xyz (m, world), target rotation 6-D, gripper command in [0, 1] (closed above 0.5)",
        "expert_ee_pose_layout": "per arm: position xyz (m, world), quaternion w x y z; the pose reached after the step",
        "generator": concat!("equibench scripted_demos ", env!("CARGO_PKG_VERSION")),
    });
    // One partial folder per process: shards of a job array may record the same
    // dataset at once into a shared folder. The same key gives the same bytes, so
    // when another process's copy lands first, ours is dropped and theirs used.
    let partial = dir.with_extension(format!("zarr.partial-{}", std::process::id()));
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|error| ZarrError::Io { path: partial.clone(), error })?;
    }
    write(&partial, &accepted, &spec, &attrs)?;
    if let Err(error) = std::fs::rename(&partial, &dir) {
        if dir.join(".zattrs").is_file() {
            std::fs::remove_dir_all(&partial).map_err(|error| ZarrError::Io { path: partial.clone(), error })?;
            return Ok((dir, true));
        }
        return Err(ZarrError::Io { path: dir.clone(), error }.into());
    }
    Ok((dir, false))
}

fn write(dir: &Path, episodes: &[RecordedEpisode], spec: &tasks::TaskSpec, attrs: &Value) -> Result<(), DatasetError> {
    let steps: usize = episodes.iter().map(|e| e.steps).sum();
    let width = arm_row::WIDTH * spec.arms;
    let cat_f32 =
        |f: fn(&RecordedEpisode) -> &Vec<f32>| episodes.iter().flat_map(|e| f(e).iter().copied()).collect::<Vec<f32>>();
    zarr::write_group(dir, Some(attrs))?;
    zarr::write_group(&dir.join("data"), None)?;
    zarr::write_group(&dir.join("meta"), None)?;
    let arrays = [
        ("data/point_cloud", vec![steps, spec.cloud_points, 6], Data::F32(cat_f32(|e| &e.clouds))),
        ("data/state", vec![steps, width], Data::F32(cat_f32(|e| &e.states))),
        ("data/action", vec![steps, width], Data::F32(cat_f32(|e| &e.actions))),
        (
            "data/expert_ee_pose",
            vec![steps, 7 * spec.arms],
            Data::F64(episodes.iter().flat_map(|e| e.reached.iter().copied()).collect()),
        ),
    ];
    for (name, shape, data) in arrays {
        zarr::write_array(&dir.join(name), &Array { shape, data }, CHUNK_ROWS)?;
    }
    let ends: Vec<i64> = episodes
        .iter()
        .scan(0i64, |acc, e| {
            *acc += e.steps as i64;
            Some(*acc)
        })
        .collect();
    zarr::write_array(
        &dir.join("meta/episode_ends"),
        &Array { shape: vec![ends.len()], data: Data::I64(ends) },
        CHUNK_ROWS,
    )?;
    Ok(())
}

/// A dataset read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub path: PathBuf,
    pub attrs: Value,
    pub task: TaskName,
    pub setting: Setting,
    /// `[T, N, 6]`
    pub point_cloud: Array,
    /// `[T, 10·arms]`
    pub state: Array,
    /// `[T, 10·arms]`
    pub action: Array,
    /// `[T, 7·arms]`
    pub expert_ee_pose: Array,
    /// Cumulative step counts, one per episode.
    pub episode_ends: Vec<usize>,
}

/// Reads and checks a dataset: format version, task, shapes, episode ends.
pub fn read(dir: &Path) -> Result<Dataset, DatasetError> {
    let invalid = |what: String| DatasetError::Invalid { path: dir.to_owned(), what };
    let attrs = zarr::read_attrs(dir)?;
    if attrs["format_version"] != json!(FORMAT_VERSION) {
        return Err(invalid(format!(
            "format_version is {}, this build reads {FORMAT_VERSION}",
            attrs["format_version"]
        )));
    }
    let task: TaskName = attrs["task"].as_str().ok_or_else(|| invalid("no task attribute".into()))?.parse()?;
    let spec = task.make().spec().clone();
    let setting: Setting = attrs["setting"].as_str().unwrap_or("").parse().map_err(invalid)?;
    let get = |name: &str| zarr::read_array(&dir.join(name));
    let (point_cloud, state, action, expert_ee_pose) =
        (get("data/point_cloud")?, get("data/state")?, get("data/action")?, get("data/expert_ee_pose")?);
    let ends = match get("meta/episode_ends")?.data {
        Data::I64(v) => v,
        _ => return Err(invalid("meta/episode_ends is not int64".into())),
    };
    let steps = point_cloud.shape[0];
    let expect = [
        ("data/point_cloud", &point_cloud.shape, vec![steps, spec.cloud_points, 6]),
        ("data/state", &state.shape, vec![steps, arm_row::WIDTH * spec.arms]),
        ("data/action", &action.shape, vec![steps, arm_row::WIDTH * spec.arms]),
        ("data/expert_ee_pose", &expert_ee_pose.shape, vec![steps, 7 * spec.arms]),
    ];
    for (name, got, want) in expect {
        if *got != want {
            return Err(invalid(format!("{name} has shape {got:?}, expected {want:?} for {task}")));
        }
    }
    let monotone = ends.windows(2).all(|w| w[0] < w[1]) && ends.first().is_some_and(|&e| e > 0);
    if !monotone || ends.last().copied() != Some(steps as i64) {
        return Err(invalid(format!("meta/episode_ends {ends:?} does not partition {steps} steps")));
    }
    Ok(Dataset {
        path: dir.to_owned(),
        attrs,
        task,
        setting,
        point_cloud,
        state,
        action,
        expert_ee_pose,
        episode_ends: ends.iter().map(|&e| e as usize).collect(),
    })
}
