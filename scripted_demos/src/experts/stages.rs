//! A small executor for experts that move several arms through stages in step:
//! each stage gives every arm a target position (task frame, gripper pointing
//! down) and a gripper command, and ends when every arm has arrived (a stage that
//! only changes grippers ends after one step). A stage is re-planned from the
//! true state at every step, so an arm reaching for a point of a settling cloth
//! follows it and closes on it, not on where it was.

use nalgebra::Vector3;
use sim::world::ArmCommand;
use tasks::Episode;
use tasks::common::{frame_from_zx, pose};

/// Arrival tolerance (m): below the cloth's layer spacing, so that the particle
/// nearest to a closing gripper is the one it reached for.
const ARRIVED: f64 = 0.001;

#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// Per arm: target position (task frame) and gripper command.
    pub targets: Vec<(Vector3<f64>, f64)>,
    /// A speed (m/s) below the arms' limit for this stage, to move cloth gently.
    pub speed: Option<f64>,
}

impl Stage {
    pub fn new(targets: Vec<(Vector3<f64>, f64)>) -> Self {
        Self { targets, speed: None }
    }

    pub fn at_speed(self, speed: f64) -> Self {
        Self { speed: Some(speed), ..self }
    }
}

#[derive(Debug, Default)]
pub struct Stages {
    index: usize,
    /// Whether the current stage's commands have been sent at least once.
    issued: bool,
}

impl Stages {
    /// The commands for this step; `plan(i)` gives stage `i` (None: hold still).
    pub fn act(&mut self, episode: &Episode, mut plan: impl FnMut(usize) -> Option<Stage>) -> Vec<ArmCommand> {
        let world = episode.world();
        let arrived = |stage: &Stage| {
            world.arms.iter().zip(&stage.targets).all(|(a, (t, _))| (a.local.translation.vector - t).norm() <= ARRIVED)
        };
        let mut current = plan(self.index);
        if current.as_ref().is_some_and(|s| arrived(s) && self.issued) {
            self.index += 1;
            self.issued = false;
            current = plan(self.index);
        }
        let down = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let commands = match &current {
            Some(stage) => stage
                .targets
                .iter()
                .zip(&world.arms)
                .map(|((t, g), arm)| {
                    let here = arm.local.translation.vector;
                    let reach = stage.speed.map_or(f64::MAX, |v| v / sim::world::CONTROL_HZ);
                    let d = t - here;
                    let aim = if d.norm() > reach { here + d * (reach / d.norm()) } else { *t };
                    ArmCommand { target: world.to_world(&pose(aim, down)), gripper: *g }
                })
                .collect(),
            None => world
                .arms
                .iter()
                .map(|a| ArmCommand { target: a.pose, gripper: if a.closed { 1.0 } else { 0.0 } })
                .collect(),
        };
        self.issued = true;
        commands
    }
}
