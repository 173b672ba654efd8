//! `equibench._native`: the tasks, their experts and the SE(3) metric for Python.
//! The Gymnasium classes around it are pure Python (`python/equibench/env.py`);
//! this module holds the one episode loop the CLI uses too, so a Python rollout is
//! the CLI's rollout. Arrays cross as flat lists and native-endian f32 bytes, which
//! the Python side views with numpy without copying them again.

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use sim::arm_row;
use sim::se3::{Pose, from_matrix};
use std::str::FromStr;
use tasks::{Controller, Episode, Outcome, Setting, TaskName, TaskSpec};

fn value_error(message: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(message.to_string())
}

fn parse_task(task: &str) -> PyResult<TaskName> {
    TaskName::from_str(task).map_err(value_error)
}

fn parse_setting(setting: &str) -> PyResult<Setting> {
    Setting::from_str(setting).map_err(value_error)
}

/// A seed as the CLI takes one: an integer in [0, 2⁶⁴).
fn parse_seed(what: &str, seed: &Bound<'_, PyAny>) -> PyResult<u64> {
    seed.extract::<u64>().map_err(|_| value_error(format!("{what} must be an integer from 0 to 2**64 - 1, not {seed}")))
}

fn f32_bytes<'py>(py: Python<'py>, values: impl Iterator<Item = f32>) -> Bound<'py, PyBytes> {
    let bytes: Vec<u8> = values.flat_map(f32::to_ne_bytes).collect();
    PyBytes::new(py, &bytes)
}

/// The outcome as a word.
fn outcome_name(outcome: &Outcome) -> &'static str {
    match outcome {
        Outcome::Success => "success",
        Outcome::Timeout => "timeout",
        Outcome::Fell(_) => "fell",
        Outcome::SimFailure(_) => "sim_failure",
    }
}

/// An episode under way and its score after its last step: a task's score can cost
/// as much as a physics step (an IoU, a garment's silhouette), so it is computed
/// once per step, not at every question.
struct Scored {
    episode: Episode,
    progress: f64,
    outcome: Option<Outcome>,
}

impl Scored {
    fn new(episode: Episode) -> Self {
        let mut scored = Self { episode, progress: 0.0, outcome: None };
        scored.rescore();
        scored
    }

    fn rescore(&mut self) {
        (self.progress, self.outcome) = (self.episode.task.progress(), self.episode.outcome());
    }
}

/// One task in one setting, reset by episode seed: the episode `bench eval` runs
/// for that seed. Not shared between threads (`unsendable`): one per environment.
#[pyclass(unsendable, module = "equibench._native")]
pub struct Env {
    task: TaskName,
    setting: Setting,
    spec: TaskSpec,
    current: Option<Scored>,
    expert: Box<dyn Controller>,
    /// The expert's action row for the step it was asked at (asking twice must not
    /// advance a scripted expert's phase twice).
    expert_row: Option<(usize, Vec<f64>)>,
}

impl Env {
    fn started(&self, what: &str) -> PyResult<&Scored> {
        self.current.as_ref().ok_or_else(|| PyRuntimeError::new_err(format!("{what}: call reset() first")))
    }

    /// The episode, refused once it has ended.
    fn running(&self, what: &str) -> PyResult<&Episode> {
        let current = self.started(what)?;
        match current.outcome.as_ref().map(outcome_name) {
            Some(ended) => Err(PyRuntimeError::new_err(format!(
                "{what}: the episode (seed {}) has ended ({ended} after {} steps); call reset()",
                current.episode.seed, current.episode.steps
            ))),
            None => Ok(&current.episode),
        }
    }

    fn width(&self) -> usize {
        arm_row::WIDTH * self.spec.arms
    }
}

#[pymethods]
impl Env {
    /// `task` and `setting` as the CLI takes them (`open_door`, `T`, `NP` or `NPO`).
    #[new]
    fn new(task: &str, setting: &str) -> PyResult<Self> {
        let task = parse_task(task)?;
        let setting = parse_setting(setting)?;
        let spec = task.make().spec().clone();
        let expert = scripted_demos::expert_for(task);
        Ok(Self { task, setting, spec, current: None, expert, expert_row: None })
    }

    #[getter]
    fn task(&self) -> &'static str {
        self.task.as_str()
    }

    #[getter]
    fn setting(&self) -> &'static str {
        self.setting.as_str()
    }

    #[getter]
    fn arms(&self) -> usize {
        self.spec.arms
    }

    #[getter]
    fn cloud_points(&self) -> usize {
        self.spec.cloud_points
    }

    #[getter]
    fn step_limit(&self) -> usize {
        self.spec.step_limit_in(self.setting)
    }

    /// Starts the episode of `seed` (an episode seed, e.g. `eval_seed(base, i)`)
    /// with a fresh expert.
    fn reset(&mut self, seed: &Bound<'_, PyAny>) -> PyResult<()> {
        let seed = parse_seed("seed", seed)?;
        self.current = Some(Scored::new(Episode::new(self.task.make(), self.setting, seed)));
        self.expert = scripted_demos::expert_for(self.task);
        self.expert_row = None;
        Ok(())
    }

    /// The observation now: (cloud `[N·6]` f32 bytes, state `[10·arms]` f32 bytes,
    /// rays that hit before sampling).
    fn observe<'py>(&mut self, py: Python<'py>) -> PyResult<(Bound<'py, PyBytes>, Bound<'py, PyBytes>, usize)> {
        self.started("observe")?;
        let obs = self.current.as_mut().expect("started").episode.observe();
        let state = scripted_demos::dataset::state_vector(&obs);
        Ok((f32_bytes(py, obs.cloud.iter().flatten().copied()), f32_bytes(py, state.into_iter()), obs.visible_points))
    }

    /// One control step with an action row of `shape` (checked: `[10·arms]`,
    /// every number finite), decoded per arm as the rollout engine decodes a
    /// network's rows.
    fn step(&mut self, action: Vec<f64>, shape: Vec<usize>) -> PyResult<()> {
        self.running("step")?;
        let width = self.width();
        if shape != [width] {
            return Err(value_error(format!(
                "action has shape {shape:?}, but {} takes one row of {width} numbers ({} per arm × {} arm{})",
                self.task,
                arm_row::WIDTH,
                self.spec.arms,
                if self.spec.arms == 1 { "" } else { "s" }
            )));
        }
        if let Some((i, x)) = action.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(value_error(format!("action[{i}] is {x}: every number of an action must be finite")));
        }
        for (k, row) in arm_row::arms(&action).enumerate() {
            if sim::se3::from_rot6d(arm_row::rotation_columns(row)).is_err() {
                let at = k * arm_row::WIDTH + arm_row::ROTATION.start;
                return Err(value_error(format!(
                    "action[{at}:{}] (arm {k}'s two rotation columns) are parallel or zero: {:?}; \
                     no rotation is made of them",
                    at + 6,
                    &row[arm_row::ROTATION]
                )));
            }
        }
        let current = self.current.as_mut().expect("running");
        let episode = &mut current.episode;
        let commands: Vec<_> = arm_row::arms(&action)
            .zip(&episode.world().arms)
            .map(|(row, arm)| arm_row::decode(row, &arm.pose))
            .collect();
        episode.step(&commands);
        current.rescore();
        Ok(())
    }

    /// An RGB image of the scene now, `height × width × 3` bytes (`Episode::render`).
    fn render<'py>(&mut self, py: Python<'py>, width: u32, height: u32) -> PyResult<Bound<'py, PyBytes>> {
        self.started("render")?;
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(value_error(format!("render size {width}×{height}: each side must be 16 to 4096 pixels")));
        }
        let image = self.current.as_mut().expect("started").episode.render(width, height);
        Ok(PyBytes::new(py, &image))
    }

    /// The scripted expert's action row for this step, at full precision (f64).
    fn expert_action(&mut self) -> PyResult<Vec<f64>> {
        let steps = self.running("expert_action")?.steps;
        if let Some((at, row)) = &self.expert_row
            && *at == steps
        {
            return Ok(row.clone());
        }
        let episode = &self.current.as_ref().expect("running").episode;
        let commands = self.expert.act(episode, None);
        let row: Vec<f64> = commands.iter().flat_map(|c| arm_row::encode_f64(&c.target, c.gripper)).collect();
        self.expert_row = Some((steps, row.clone()));
        Ok(row)
    }

    /// (steps, progress, outcome word or None, the simulator failure's message or
    /// None, end-effector poses `[arms·16]` row-major 4×4, gripper states, slips).
    #[allow(clippy::type_complexity)]
    fn status(&self) -> PyResult<(usize, f64, Option<&'static str>, Option<String>, Vec<f64>, Vec<f64>, usize)> {
        let Scored { episode, progress, outcome } = self.started("status")?;
        let arms = &episode.world().arms;
        let poses = arms.iter().flat_map(|a| a.pose.to_homogeneous().transpose().iter().copied().collect::<Vec<_>>());
        Ok((
            episode.steps,
            *progress,
            outcome.as_ref().map(outcome_name),
            episode.failure.as_ref().map(|f| f.to_string()),
            poses.collect(),
            arms.iter().map(|a| if a.closed { 1.0 } else { 0.0 }).collect(),
            episode.slips.len(),
        ))
    }
}

/// The step limit of `task` in `setting` (NPO's includes the transit's steps).
#[pyfunction]
fn step_limit(task: &str, setting: &str) -> PyResult<usize> {
    Ok(parse_task(task)?.make().spec().step_limit_in(parse_setting(setting)?))
}

/// The seed of evaluation episode `i` of a cell seeded `base` (`bench eval --seed base`).
#[pyfunction]
fn eval_seed(base: &Bound<'_, PyAny>, i: usize) -> PyResult<u64> {
    Ok(tasks::eval_seed(checked_base(base)?, i))
}

/// The seed of demonstration `i` of a dataset seeded `base` (`bench demos --seed base`).
#[pyfunction]
fn demo_seed(base: &Bound<'_, PyAny>, i: usize) -> PyResult<u64> {
    Ok(tasks::demo_seed(checked_base(base)?, i))
}

fn checked_base(base: &Bound<'_, PyAny>) -> PyResult<u64> {
    let base = parse_seed("base", base)?;
    if base >= tasks::SEED_LIMIT {
        return Err(value_error(format!(
            "base {base} must be below 2**31, where demo and evaluation seeds stay apart"
        )));
    }
    Ok(base)
}

fn pose(what: &str, m: &[f64]) -> PyResult<Pose> {
    let m = nalgebra::Matrix4::from_row_slice(m);
    from_matrix(&m).map_err(|e| value_error(format!("{what}: {e}")))
}

/// The paper's geodesic distance between two poses given as row-major 4×4
/// homogeneous matrices (16 numbers each; the shapes are checked in Python).
#[pyfunction]
fn geodesic_distance(a: Vec<f64>, b: Vec<f64>) -> PyResult<f64> {
    Ok(sim::se3::geodesic_distance(&pose("a", &a)?, &pose("b", &b)?))
}

/// The paper's Table 2 metric between two trajectories `[steps, arms, 4, 4]`
/// (flat, row-major, with their step and arm counts).
#[pyfunction]
fn trajectory_distance(a: Vec<f64>, a_steps: usize, b: Vec<f64>, b_steps: usize, arms: usize) -> PyResult<f64> {
    let poses = |what: &str, flat: &[f64], steps: usize| -> PyResult<Vec<Vec<Pose>>> {
        if flat.len() != steps * arms * 16 {
            return Err(value_error(format!("{what} holds {} numbers, not {steps}·{arms}·16", flat.len())));
        }
        (0..steps)
            .map(|s| {
                (0..arms)
                    .map(|k| pose(&format!("{what}[{s}, {k}]"), &flat[(s * arms + k) * 16..][..16]))
                    .collect::<PyResult<Vec<_>>>()
            })
            .collect()
    };
    sim::se3::trajectory_distance(&poses("a", &a, a_steps)?, &poses("b", &b, b_steps)?)
        .ok_or_else(|| value_error("trajectories must have at least one step and one arm"))
}

/// The expert's episode of `seed` run entirely in Rust by `tasks::rollout`, with
/// an observation captured every step when `observe` (the work a Python loop that
/// reads observations does): (outcome word, steps, progress). For timing the Python
/// loop against, and for checking it.
#[pyfunction]
fn expert_rollout(
    task: &str,
    setting: &str,
    seed: &Bound<'_, PyAny>,
    observe: bool,
) -> PyResult<(&'static str, usize, f64)> {
    let (task, setting, seed) = (parse_task(task)?, parse_setting(setting)?, parse_seed("seed", seed)?);
    let mut episode = Episode::new(task.make(), setting, seed);
    let rollout = tasks::rollout(&mut episode, &mut *scripted_demos::expert_for(task), observe, |_, _, _| {});
    Ok((outcome_name(&rollout.outcome), rollout.steps, rollout.progress))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add("TASKS", tasks::TASKS.to_vec())?;
    m.add("TRANSIT_STEPS", tasks::transit::TRANSIT_STEPS)?;
    m.add("SETTINGS", Setting::ALL.iter().map(|s| s.as_str()).collect::<Vec<_>>())?;
    m.add("ARM_WIDTH", arm_row::WIDTH)?;
    m.add_function(wrap_pyfunction!(eval_seed, m)?)?;
    m.add_function(wrap_pyfunction!(step_limit, m)?)?;
    m.add_function(wrap_pyfunction!(demo_seed, m)?)?;
    m.add_function(wrap_pyfunction!(geodesic_distance, m)?)?;
    m.add_function(wrap_pyfunction!(trajectory_distance, m)?)?;
    m.add_function(wrap_pyfunction!(expert_rollout, m)?)?;
    Ok(())
}
