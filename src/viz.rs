//! Rerun recordings of rollouts and demonstrations (`bench viz`, `bench demos --viz`).
//! Everything that talks to rerun lives here, behind the `viz` feature; a rollout
//! without a [`Recorder`] runs none of it.
//!
//! Entities, one tree per episode under `episode_<i>/`, on the `step` timeline (the
//! control step; the state logged at step s is the one the policy saw before acting):
//! - `bodies/<n>`: collider n of the scene as a mesh in its own frame (logged once,
//!   static), posed in the world by a transform every step;
//! - `cloth`: the cloth's triangle mesh (world), every step;
//! - `cloud`: the observed point cloud with its colours, at the steps that captured one;
//! - `arm_<a>/pose`: the end-effector pose (a transform with axes);
//!   `arm_<a>/gripper`: 1 closed, 0 open; `arm_<a>/slip`: a text line at each step
//!   in which its grip slipped (let go on its own);
//! - `arm_<a>/executed`: the end-effector path so far;
//!   `arm_<a>/expert`: the expert's path from the same seed (static, rollouts only);
//! - `arm_<a>/chunk`: each predicted chunk's positions, at the step it was planned;
//! - `arm_<a>/denoising`: ET-SEED's intermediate poses of that plan, H^K red → H¹ green
//!   (points at the positions, arrows along the grippers' z axes);
//! - `progress` (the task's score in [0, 1]) and `success` (0 or 1), every step;
//!   `outcome`: one text line when the episode ends.

use crate::cell::Scripted;
use crate::eval;
use crate::rollouts::{self, RolloutObserver};
use anyhow::{Context, Result, anyhow};
use policy::policy::Policy;
use re_sdk::{RecordingStream, RecordingStreamBuilder};
use re_sdk_types::archetypes::{
    Arrows3D, LineStrips3D, Mesh3D, Points3D, Scalars, TextLog, Transform3D, TransformAxes3D,
};
use re_sdk_types::datatypes::Quaternion;
use sim::convert::pose_from_glam;
use sim::rapier3d::parry::shape::Shape;
use sim::se3::Pose;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use tasks::{Episode, Observation, Outcome, Rollout, Setting, TaskName, rollout};

/// The rerun version recordings are written with (the viewer must match).
pub const RERUN_VERSION: &str = "0.36.3";

/// The timeline every entity is logged on.
pub const TIMELINE: &str = "step";

/// Where a recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// An .rrd file, written beside it as `.partial` and renamed when complete.
    File(PathBuf),
    /// A rerun viewer started on this machine (`rerun` on the PATH).
    Spawn,
}

/// One recording of any number of episodes.
pub struct Recorder {
    rec: RecordingStream,
    /// The partial file and its final name.
    file: Option<(PathBuf, PathBuf)>,
    /// Colliders whose mesh is logged, per episode.
    meshes: HashSet<(usize, u32)>,
    /// The end-effector path so far, per episode and arm.
    executed: Vec<Vec<Vec<[f32; 3]>>>,
    /// The first logging error: reported by [`Recorder::finish`], which then keeps no file.
    error: Option<anyhow::Error>,
}

impl Recorder {
    pub fn new(target: &Target) -> Result<Self> {
        let builder = RecordingStreamBuilder::new("equibench");
        let (rec, file) = match target {
            Target::File(path) => {
                let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
                if !dir.is_dir() {
                    return Err(anyhow!("cannot write {}: folder {} does not exist", path.display(), dir.display()));
                }
                let partial = PathBuf::from(format!("{}.partial", path.display()));
                let rec = builder.save(&partial).with_context(|| format!("cannot write {}", partial.display()))?;
                (rec, Some((partial, path.clone())))
            }
            Target::Spawn => {
                // rerun's own message runs over many lines: its first says what failed.
                let rec = builder.spawn().map_err(|e| {
                    let first = e.to_string().lines().next().unwrap_or_default().to_owned();
                    anyhow!("cannot start the rerun viewer ({first}); install it with `pip install rerun-sdk=={RERUN_VERSION}`")
                })?;
                (rec, None)
            }
        };
        Ok(Self { rec, file, meshes: HashSet::new(), executed: Vec::new(), error: None })
    }

    /// Flushes the recording; a file target lands under its final name only now.
    pub fn finish(mut self) -> Result<()> {
        let rec = std::mem::replace(&mut self.rec, RecordingStream::disabled());
        let flushed = rec.flush_blocking();
        drop(rec); // the file sink writes its footer and closes the file
        let problem = self.error.take().or_else(|| flushed.err().map(|e| anyhow!("flushing the recording: {e}")));
        match (problem, self.file.take()) {
            (Some(e), Some((partial, _))) => {
                let _ = std::fs::remove_file(&partial);
                Err(e)
            }
            (Some(e), None) => Err(e),
            (None, Some((partial, path))) => std::fs::rename(&partial, &path)
                .with_context(|| format!("moving {} to {}", partial.display(), path.display())),
            (None, None) => Ok(()),
        }
    }

    fn log(&mut self, path: String, what: &impl re_sdk::AsComponents) {
        let logged = self.rec.log(path.as_str(), what);
        self.keep_first_error(&path, logged);
    }

    fn log_static(&mut self, path: String, what: &impl re_sdk::AsComponents) {
        let logged = self.rec.log_static(path.as_str(), what);
        self.keep_first_error(&path, logged);
    }

    fn keep_first_error(&mut self, path: &str, logged: re_sdk::RecordingStreamResult<()>) {
        if let Err(e) = logged
            && self.error.is_none()
        {
            self.error = Some(anyhow!("logging {path}: {e}"));
        }
    }

    /// The state of episode `i` at its current step, and `observation` if one was captured.
    pub fn step(&mut self, i: usize, episode: &Episode, observation: Option<&Observation>) {
        self.rec.set_time_sequence(TIMELINE, episode.steps as i64);
        let root = format!("episode_{i}");
        let world = episode.world();
        for (handle, collider) in world.physics.colliders.iter() {
            if collider.is_sensor() {
                continue; // the cameras' view of the cloth, logged as `cloth` below
            }
            let n = handle.into_raw_parts().0;
            let entity = format!("{root}/bodies/{n}");
            if self.meshes.insert((i, n))
                && let Some(mesh) = mesh_of(collider.shape(), palette(n as usize))
            {
                self.log_static(entity.clone(), &mesh);
            }
            self.log(entity, &transform(&world.to_world(&pose_from_glam(collider.position()))));
        }
        if let Some(cloth) = episode.task.cloth().and_then(|c| c.trimesh()) {
            let f = world.frame.cast::<f32>();
            let vertices: Vec<[f32; 3]> =
                cloth.vertices().iter().map(|v| (f * nalgebra::Point3::new(v.x, v.y, v.z)).coords.into()).collect();
            let mesh = Mesh3D::new(vertices)
                .with_triangle_indices(cloth.indices().iter().copied())
                .with_albedo_factor(0xD9_73_4A_FF);
            self.log(format!("{root}/cloth"), &mesh);
        }
        if let Some(obs) = observation {
            let points = Points3D::new(obs.cloud.iter().map(|p| [p[0], p[1], p[2]]))
                .with_colors(obs.cloud.iter().map(|p| rgb([p[3], p[4], p[5]])))
                .with_radii([0.003]);
            self.log(format!("{root}/cloud"), &points);
        }
        if self.executed.len() <= i {
            self.executed.resize_with(i + 1, Vec::new);
        }
        self.executed[i].resize_with(world.arms.len(), Vec::new);
        for (a, arm) in world.arms.iter().enumerate() {
            let arm_root = format!("{root}/arm_{a}");
            if episode.steps == 0 {
                self.log_static(format!("{arm_root}/pose"), &TransformAxes3D::new(0.05));
            }
            self.log(format!("{arm_root}/pose"), &transform(&arm.pose));
            self.log(format!("{arm_root}/gripper"), &Scalars::single(if arm.closed { 1.0 } else { 0.0 }));
            if episode.slips.iter().any(|s| s.arm == a && s.step == episode.steps) {
                self.log(format!("{arm_root}/slip"), &TextLog::new(format!("grip slipped at step {}", episode.steps)));
            }
            self.executed[i][a].push(position(&arm.pose));
            let strip = LineStrips3D::new([self.executed[i][a].clone()]).with_colors([0x33_66_FF_FF]);
            self.log(format!("{arm_root}/executed"), &strip);
        }
        self.log(format!("{root}/progress"), &Scalars::single(episode.task.progress()));
        let success = matches!(episode.outcome(), Some(Outcome::Success));
        self.log(format!("{root}/success"), &Scalars::single(if success { 1.0 } else { 0.0 }));
    }

    /// The expert's end-effector path of episode `i` (`[steps + 1][arms]`), static.
    pub fn expert(&mut self, i: usize, trajectory: &[Vec<Pose>]) {
        let arms = trajectory.first().map_or(0, Vec::len);
        for a in 0..arms {
            let strip: Vec<[f32; 3]> = trajectory.iter().map(|step| position(&step[a])).collect();
            let strips = LineStrips3D::new([strip]).with_colors([0x22_AA_44_FF]);
            self.log_static(format!("episode_{i}/arm_{a}/expert"), &strips);
        }
    }

    /// A plan of episode `i` at its current step: the chunk `[Tp][D]` and the
    /// sampler's intermediate chunks `[S][Tp][D]` (rows as `bench`'s actions).
    pub fn plan(&mut self, i: usize, episode: &Episode, chunk: &[Vec<f32>], path: &[Vec<Vec<f32>>]) {
        self.rec.set_time_sequence(TIMELINE, episode.steps as i64);
        let arms = episode.world().arms.len();
        for a in 0..arms {
            let arm_root = format!("episode_{i}/arm_{a}");
            let strip = LineStrips3D::new([poses(chunk, a).iter().map(position).collect::<Vec<_>>()])
                .with_colors([0xFF_AA_00_FF]);
            self.log(format!("{arm_root}/chunk"), &strip);
            if !path.is_empty() {
                let s = path.len();
                let steps: Vec<Vec<Pose>> = path.iter().map(|rows| poses(rows, a)).collect();
                let points: Vec<[f32; 3]> = steps.iter().flatten().map(position).collect();
                // The gripper's z axis, 2 cm long.
                let approach: Vec<[f32; 3]> = steps
                    .iter()
                    .flatten()
                    .map(|p| (p.rotation * nalgebra::Vector3::z() * 0.02).cast::<f32>().into())
                    .collect();
                let colours: Vec<u32> = (0..s)
                    .flat_map(|k| {
                        let t = if s > 1 { k as f32 / (s - 1) as f32 } else { 1.0 };
                        std::iter::repeat_n(rgb([1.0 - t, t, 0.2]), steps[k].len())
                    })
                    .collect();
                let cloud = Points3D::new(points.clone()).with_colors(colours.clone()).with_radii([0.002]);
                self.log(format!("{arm_root}/denoising"), &cloud);
                let arrows = Arrows3D::from_vectors(approach).with_origins(points).with_colors(colours);
                self.log(format!("{arm_root}/denoising"), &arrows);
            }
        }
    }

    /// Episode `i` has ended: its final state and one line saying how.
    pub fn end(&mut self, i: usize, episode: &Episode) {
        self.step(i, episode, None);
        let how = match episode.outcome() {
            Some(Outcome::Success) => "success".to_owned(),
            Some(Outcome::Timeout) => "timeout".to_owned(),
            Some(Outcome::Fell(body)) => format!("'{body}' fell off the work surface"),
            Some(Outcome::SimFailure(f)) => format!("simulator failure: {f}"),
            None => "stopped".to_owned(),
        };
        let line = format!(
            "{} {} seed {}: {how} after {} steps",
            episode.spec().name,
            episode.setting,
            episode.seed,
            episode.steps
        );
        self.log(format!("episode_{i}/outcome"), &TextLog::new(line));
    }
}

/// A recording abandoned on an error leaves no `.partial` file behind.
impl Drop for Recorder {
    fn drop(&mut self) {
        if let Some((partial, _)) = self.file.take() {
            let rec = std::mem::replace(&mut self.rec, RecordingStream::disabled());
            drop(rec);
            let _ = std::fs::remove_file(partial);
        }
    }
}

/// Who acts in a recorded rollout.
pub enum Actor<'a> {
    /// The expert or `still`, one episode after another.
    Scripted(Scripted),
    /// A trained policy, rolled out batched as in `bench eval`.
    Policy(&'a mut dyn Policy),
}

/// Records one rollout of `actor` per seed of `task` in `setting` (episode i is
/// `episode_<i>`), with the expert's path of each; returns the rollouts. Trained
/// policies see exactly what `bench eval` gives them, so the outcomes are its.
pub fn record_rollouts(
    task: TaskName,
    actor: Actor,
    setting: Setting,
    seeds: &[u64],
    target: &Target,
) -> Result<Vec<Rollout>> {
    let actor_is_expert = matches!(actor, Actor::Scripted(Scripted::Expert));
    let mut rec = Recorder::new(target)?;
    let rollouts = match actor {
        Actor::Scripted(scripted) => record_scripted(&mut rec, task, scripted, setting, seeds),
        Actor::Policy(policy) => rollouts::rollouts_observed(policy, task, setting, seeds, Some(&mut rec)),
    };
    // The expert is deterministic given the seed: its own rollouts are the reference.
    let experts = if actor_is_expert {
        rollouts.iter().map(|r| r.ee_trajectory.clone()).collect()
    } else {
        eval::expert_trajectories(task, setting, seeds)
    };
    for (i, path) in experts.iter().enumerate() {
        rec.expert(i, path);
    }
    rec.finish()?;
    Ok(rollouts)
}

/// Records the expert's episodes of `seeds` (a dataset's `episode_seeds`): the
/// same episodes, step for step, as the demonstrations recorded from them.
pub fn record_demos(task: TaskName, setting: Setting, seeds: &[u64], target: &Target) -> Result<Vec<Rollout>> {
    let mut rec = Recorder::new(target)?;
    let rollouts = record_scripted(&mut rec, task, Scripted::Expert, setting, seeds);
    rec.finish()?;
    Ok(rollouts)
}

/// Episodes one after another, observing every step (as the demos do).
fn record_scripted(
    rec: &mut Recorder,
    task: TaskName,
    scripted: Scripted,
    setting: Setting,
    seeds: &[u64],
) -> Vec<Rollout> {
    seeds
        .iter()
        .enumerate()
        .map(|(i, &seed)| {
            let mut episode = Episode::new(task.make(), setting, seed);
            let r = rollout(&mut episode, &mut *scripted.controller(task), true, |e, obs, _| rec.step(i, e, obs));
            rec.end(i, &episode);
            r
        })
        .collect()
}

impl RolloutObserver for Recorder {
    fn before_step(&mut self, i: usize, episode: &Episode, observation: Option<&Observation>) {
        self.step(i, episode, observation);
    }

    fn planned(&mut self, i: usize, episode: &Episode, chunk: &[Vec<f32>], path: &[Vec<Vec<f32>>]) {
        self.plan(i, episode, chunk, path);
    }

    fn finished(&mut self, i: usize, episode: &Episode) {
        self.end(i, episode);
    }
}

/// Arm `a`'s pose in each action row, read as the rollouts read it.
fn poses(rows: &[Vec<f32>], a: usize) -> Vec<Pose> {
    let w = sim::arm_row::WIDTH;
    rows.iter().map(|r| sim::arm_row::decode(&r[w * a..w * (a + 1)], &Pose::identity()).target).collect()
}

fn position(p: &Pose) -> [f32; 3] {
    let t = p.translation.vector;
    [t.x as f32, t.y as f32, t.z as f32]
}

fn transform(p: &Pose) -> Transform3D {
    let q = p.rotation.quaternion();
    Transform3D::from_translation_rotation(
        position(p),
        Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

fn rgb(c: [f32; 3]) -> u32 {
    let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u32;
    (byte(c[0]) << 24) | (byte(c[1]) << 16) | (byte(c[2]) << 8) | 0xFF
}

/// A colour per collider, so neighbouring bodies stand apart.
fn palette(n: usize) -> u32 {
    const COLOURS: [u32; 6] =
        [0x8C_8C_8C_FF, 0x4C_72_B0_FF, 0xDD_84_52_FF, 0x55_A8_68_FF, 0xC4_4E_52_FF, 0x81_72_B3_FF];
    COLOURS[n % COLOURS.len()]
}

/// A collider's shape as a triangle mesh in its own frame; `None` for shapes the
/// tasks do not use (compounds, height fields).
fn mesh_of(shape: &dyn Shape, colour: u32) -> Option<Mesh3D> {
    let (vertices, triangles) = if let Some(s) = shape.as_cuboid() {
        s.to_trimesh()
    } else if let Some(s) = shape.as_ball() {
        s.to_trimesh(12, 24)
    } else if let Some(s) = shape.as_cylinder() {
        s.to_trimesh(24)
    } else if let Some(s) = shape.as_capsule() {
        s.to_trimesh(12, 24)
    } else if let Some(s) = shape.as_convex_polyhedron() {
        s.to_trimesh()
    } else if let Some(s) = shape.as_trimesh() {
        (s.vertices().to_vec(), s.indices().to_vec())
    } else {
        return None;
    };
    let vertices: Vec<[f32; 3]> = vertices.iter().map(|v| [v.x, v.y, v.z]).collect();
    Some(Mesh3D::new(vertices).with_triangle_indices(triangles).with_albedo_factor(colour))
}
