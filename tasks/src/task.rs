//! What every task provides, and the episode loop that runs any controller on any
//! task: N tasks and M controllers cost N + M code.

use crate::frame::{Setting, sample_np_transform, sample_t};
use crate::transit;
use nalgebra::{Point3, Vector3};
use rand_chacha::ChaCha8Rng;
use sim::camera::{Camera, Hit, capture, farthest_point_sampling, tetrahedral_rig};
use sim::rapier3d::prelude::ColliderHandle;
use sim::se3::Pose;
use sim::seeds::{Purpose, stream};
use sim::world::{ArmCommand, SimFailure, World, WorldConfig};
use std::any::Any;

/// Static facts about a task.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSpec {
    pub name: &'static str,
    /// End effectors (1 or 2).
    pub arms: usize,
    /// Control steps before the episode ends.
    pub step_limit: usize,
    /// Points in the observed cloud (the paper's N for the task).
    pub cloud_points: usize,
    /// The success threshold, in the units of `success_metric`.
    pub success_threshold: f64,
    /// What `success_threshold` bounds, in words.
    pub success_metric: &'static str,
    /// The cameras, fixed in the world.
    pub cameras: Vec<Camera>,
    /// The physics settings the task's world is built with.
    pub world: WorldConfig,
}

impl TaskSpec {
    /// Control steps before an episode in `setting` times out: the task's, and in NPO
    /// [`transit::TRANSIT_STEPS`] more for the way to the cell.
    pub fn step_limit_in(&self, setting: Setting) -> usize {
        self.step_limit + if setting == Setting::NPO { transit::TRANSIT_STEPS } else { 0 }
    }
}

/// Four cameras on a tetrahedron 1 m around the workspace centre (the world
/// origin, where T frames sit), with `focal` pixels of focal length on
/// `size`×`size` images: the rig every rigid task uses, at its own resolution.
pub fn default_rig(focal: f64, size: u32) -> Vec<Camera> {
    tetrahedral_rig(Point3::new(0.0, 0.0, 0.1), 1.0, focal, size, size)
}

/// One task: a scene built in a task frame, stepped at 10 Hz.
pub trait Task: Send {
    fn spec(&self) -> &TaskSpec;
    /// Builds the scene in `frame`, drawing the local initial state from `scene`.
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng);
    fn world(&self) -> &World;
    /// For settings that place the arms after the scene is built (NPO).
    fn world_mut(&mut self) -> &mut World;
    /// One control step with one command per arm (world frame).
    fn step(&mut self, commands: &[ArmCommand]) -> Result<(), SimFailure>;
    /// A continuous score in [0, 1]; 1 at or beyond the success threshold.
    fn progress(&self) -> f64;
    fn success(&self) -> bool;
    /// The colliders the cameras see, and the colour of a point on one of them.
    fn observed(&self) -> Vec<ColliderHandle>;
    fn colour(&self, collider: ColliderHandle, hit: &Hit) -> [f64; 3];
    /// Brings what the cameras see up to date (a deforming mesh); called before
    /// each capture.
    fn prepare_observation(&mut self) {}
    /// The paper's start at the object ([`Start::Object`]): one pose per arm in the task
    /// frame, drawn from `rng` after [`reset`](Self::reset); `None` for a task that
    /// offers none (its expert's approach reads nothing a cloud shows, or it has no
    /// approach). A task that gives one stores the start [`set_start`](Self::set_start)
    /// hands it, and its name is in `crate::registry::OBJECT_STARTS`.
    fn object_start(&self, _rng: &mut ChaCha8Rng) -> Option<Vec<Pose>> {
        None
    }
    /// Where an episode of this task starts its arms (the registry sets it from the
    /// task's name, `crate::registry::OBJECT_STARTS`).
    fn start(&self) -> Start {
        Start::Approach
    }
    /// Only called by the registry, with a start the task offers.
    fn set_start(&mut self, start: Start) {
        assert_eq!(start, Start::Approach, "{} has no {start} start", self.spec().name);
    }
    /// The simulated cloth, if the task has one (for recordings: the cameras see it
    /// through a sensor mesh refreshed only before captures).
    fn cloth(&self) -> Option<&sim::cloth::Cloth> {
        None
    }
    /// For experts, which read the true state of their own task type.
    fn as_any(&self) -> &dyn Any;
}

/// Where an episode's arms start, relative to the object.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Start {
    /// The task's own layout: the arm away from the object (the door's 30–40 cm in
    /// front of it, the cap's 30–40 cm above), and its expert approaches first.
    #[default]
    Approach,
    /// The paper's: the end effector at the object, where the expert's approach ends
    /// (the door's handle, the cap, the triangle's first contact), so that a policy
    /// reading only the object's cloud can tell where it is in the task.
    Object,
}

impl Start {
    pub fn as_str(self) -> &'static str {
        match self {
            Start::Approach => "approach",
            Start::Object => "object",
        }
    }
}

impl std::fmt::Display for Start {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.as_str())
    }
}

/// What a policy sees at a control step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// `[N, 6]`: xyz (world, m) and rgb in [0, 1].
    pub cloud: Vec<[f32; 6]>,
    /// Ray hits before sampling; 0 means the cloud is all zeros.
    pub visible_points: usize,
    /// One pose per arm (world).
    pub ee_poses: Vec<Pose>,
    /// One gripper state per arm: 1 closed, 0 open.
    pub grippers: Vec<f64>,
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Success,
    /// The step limit was reached without success.
    Timeout,
    /// A body fell off the work surface (`sim::world::World::fallen`, by its name): the
    /// policy's failure, which ends the episode before the body leaves the world.
    Fell(String),
    /// The simulator's watchdog stopped the episode.
    SimFailure(SimFailure),
}

/// A grip that let go without a command during an episode (see `sim::world::World::slip`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlipEvent {
    /// The control step during which it let go (1 for the first step).
    pub step: usize,
    pub arm: usize,
}

/// One episode of one task: its frame, its seeded streams, its step count.
pub struct Episode {
    pub task: Box<dyn Task>,
    pub setting: Setting,
    pub start: Start,
    pub seed: u64,
    pub frame: Pose,
    /// The arms' start poses in the task frame as the task laid them out (at the object
    /// for [`Start::Object`]). The arms start there in T and NP; in NPO they start
    /// elsewhere and experts go here first.
    pub cell_starts: Vec<Pose>,
    /// NPO: per arm, the waypoints (task frame) of the transit from its start to its
    /// laid-out start that made the cell acceptable ([`transit::plan`]); empty in T and NP.
    pub transits: Vec<Vec<Vector3<f64>>>,
    pub steps: usize,
    /// Depth noise of the cameras (m).
    pub depth_noise: f64,
    sensor: ChaCha8Rng,
    pub failure: Option<SimFailure>,
    /// The body that fell off the work surface, which ended the episode.
    pub fell: Option<String>,
    /// The grips that slipped, in order.
    pub slips: Vec<SlipEvent>,
}

/// How many cells NPO draws for one episode before it gives up (a task whose layout
/// leaves its arms no clear start in most cells is a bug of the task).
const NPO_DRAWS: usize = 1000;

/// Standard deviation of the cameras' depth noise (m).
pub const DEPTH_NOISE: f64 = 0.001;

impl Episode {
    /// Resets `task` for `seed` in `setting`, its arms at the task's start
    /// ([`Task::start`]): the frame and the local state come from separate streams,
    /// so the same seed gives the same local state in T, NP and NPO and from either
    /// start, one T frame `t`, and NP's `g` as NPO's first draw. The object start is
    /// drawn from a stream of its own after the scene.
    pub fn new(mut task: Box<dyn Task>, setting: Setting, seed: u64) -> Self {
        let start = task.start();
        let mut frames = stream(seed, Purpose::Frame);
        let t = sample_t(&mut frames);
        let mut draw_cell = || sample_np_transform(&mut frames) * t;
        let reset = |task: &mut Box<dyn Task>, frame: Pose| {
            task.reset(frame, &mut stream(seed, Purpose::Scene));
            if start == Start::Object {
                let poses =
                    task.object_start(&mut stream(seed, Purpose::Start)).expect("a task at its object start has one");
                let world = task.world_mut();
                for (i, p) in poses.iter().enumerate() {
                    world.place_arm(i, p);
                }
            }
        };
        match setting {
            Setting::T => {
                reset(&mut task, t);
                Self::started(task, setting, start, seed, t)
            }
            Setting::NP => {
                let frame = draw_cell();
                reset(&mut task, frame);
                Self::started(task, setting, start, seed, frame)
            }
            Setting::NPO => Self::object_moved(task, start, seed, t, draw_cell, reset),
        }
    }

    /// NPO: builds the cell in a frame from `draw_cell` (NP's `g·t`), then puts each
    /// arm where T would start it in the world, `t·s` for its laid-out start `s`. A
    /// cell that leaves an arm's start below its floor, inside a body's grown bounds,
    /// or with no transit to `s` ([`transit::plan_to_start`]) is drawn again: a robot
    /// stands in front of its work, not inside or under it.
    fn object_moved(
        mut task: Box<dyn Task>,
        start: Start,
        seed: u64,
        t: Pose,
        mut draw_cell: impl FnMut() -> Pose,
        mut reset: impl FnMut(&mut Box<dyn Task>, Pose),
    ) -> Self {
        for _ in 0..NPO_DRAWS {
            let frame = draw_cell();
            reset(&mut task, frame);
            let starts: Vec<Pose> = task.world().arms.iter().map(|a| a.local).collect();
            let moved: Vec<Pose> = starts.iter().map(|s| frame.inverse() * t * s).collect();
            let obstacles = transit::obstacles(&*task);
            let transits: Option<Vec<_>> = moved
                .iter()
                .zip(&starts)
                .map(|(m, s)| transit::plan_to_start(&m.translation.vector, s, &obstacles))
                .collect();
            if let Some(transits) = transits {
                let mut episode = Self::started(task, Setting::NPO, start, seed, frame);
                episode.transits = transits;
                let world = episode.task.world_mut();
                for (i, m) in moved.iter().enumerate() {
                    world.place_arm(i, m);
                }
                return episode;
            }
        }
        panic!("{}: no NPO cell in {NPO_DRAWS} draws for seed {seed} leaves its arms a clear start", task.spec().name)
    }

    /// Resets `task` in an explicit frame (for equivariance checks), with the local
    /// state of `seed`.
    pub fn in_frame(mut task: Box<dyn Task>, frame: Pose, seed: u64) -> Self {
        task.reset(frame, &mut stream(seed, Purpose::Scene));
        Self::started(task, Setting::NP, Start::Approach, seed, frame)
    }

    fn started(task: Box<dyn Task>, setting: Setting, start: Start, seed: u64, frame: Pose) -> Self {
        Self {
            start,
            cell_starts: task.world().arms.iter().map(|a| a.local).collect(),
            transits: Vec::new(),
            task,
            setting,
            seed,
            frame,
            steps: 0,
            depth_noise: DEPTH_NOISE,
            sensor: stream(seed, Purpose::Sensor),
            failure: None,
            fell: None,
            slips: Vec::new(),
        }
    }

    /// Whether every arm stands at its laid-out start ([`Episode::cell_starts`]: the
    /// task's, or at the object) within [`AT_START_METRES`] and [`AT_START_RADIANS`],
    /// its gripper open.
    pub fn at_laid_out_start(&self) -> bool {
        self.world().arms.iter().zip(&self.cell_starts).all(|(a, s)| {
            !a.closed
                && (a.local.translation.vector - s.translation.vector).norm() <= AT_START_METRES
                && a.local.rotation.angle_to(&s.rotation) <= AT_START_RADIANS
        })
    }

    /// Control steps before the episode times out ([`TaskSpec::step_limit_in`]).
    pub fn step_limit(&self) -> usize {
        self.task.spec().step_limit_in(self.setting)
    }

    pub fn spec(&self) -> &TaskSpec {
        self.task.spec()
    }

    pub fn world(&self) -> &World {
        self.task.world()
    }

    /// Captures the cloud (the task's N points) and reads the arms.
    pub fn observe(&mut self) -> Observation {
        self.observe_points(self.task.spec().cloud_points)
    }

    /// [`observe`](Self::observe) with `n` points in the cloud.
    pub fn observe_points(&mut self, n: usize) -> Observation {
        let raw = self.capture_raw();
        let cloud = farthest_point_sampling(&raw, n).iter().map(|p| p.map(|x| x as f32)).collect();
        let world = self.task.world();
        Observation {
            cloud,
            visible_points: raw.len(),
            ee_poses: world.arms.iter().map(|a| a.pose).collect(),
            grippers: world.arms.iter().map(|a| if a.closed { 1.0 } else { 0.0 }).collect(),
        }
    }

    /// Every camera's hits on the observed bodies, coloured, with depth noise: the
    /// cloud before farthest point sampling (it draws the sensor's noise).
    pub fn capture_raw(&mut self) -> Vec<sim::camera::ColouredPoint> {
        self.task.prepare_observation();
        let spec = self.task.spec();
        let task = &*self.task;
        capture(
            task.world(),
            &spec.cameras,
            &task.observed(),
            &|c, p| task.colour(c, p),
            self.depth_noise,
            &mut self.sensor,
        )
    }

    /// An RGB image `[height][width][3]` of the scene for people (`sim::camera::render`):
    /// from a camera fixed in the world 1.4 m from the workspace's centre, in front of
    /// it and above, with the arms' end effectors as spheres. It draws no noise and
    /// leaves the episode as it was.
    pub fn render(&mut self, width: u32, height: u32) -> Vec<u8> {
        self.task.prepare_observation();
        let camera = Camera::look_at(
            Point3::new(0.7, -1.0, 0.75),
            Point3::new(0.0, 0.0, 0.15),
            Vector3::z(),
            1.1 * width as f64,
            width,
            height,
        );
        let task = &*self.task;
        let shades = [[0.15, 0.3, 0.75], [0.15, 0.6, 0.3]];
        let markers: Vec<_> = task
            .world()
            .arms
            .iter()
            .enumerate()
            .map(|(i, a)| (Point3::from(a.pose.translation.vector), 0.015, shades[i % 2]))
            .collect();
        sim::camera::render(task.world(), &camera, &task.observed(), &|c, p| task.colour(c, p), &markers)
    }

    /// One control step; a simulator failure or a body fallen off the work surface
    /// ends the episode. Grips that slip during it are recorded. An episode that has
    /// ended takes no step.
    pub fn step(&mut self, commands: &[ArmCommand]) {
        if self.outcome().is_none() {
            self.advance(commands);
        }
    }

    /// [`Self::step`] whatever the outcome so far: [`rollout_through_script`] goes on
    /// past a success with it.
    fn advance(&mut self, commands: &[ArmCommand]) {
        self.steps += 1;
        let before = self.world().slips.len();
        if let Err(e) = self.task.step(commands) {
            self.failure = Some(e);
        } else {
            self.fell = self.task.world().fallen().map(str::to_owned);
        }
        let step = self.steps;
        self.slips.extend(self.task.world().slips[before..].iter().map(|&arm| SlipEvent { step, arm }));
    }

    /// `None` while the episode runs.
    pub fn outcome(&self) -> Option<Outcome> {
        if let Some(f) = &self.failure {
            Some(Outcome::SimFailure(f.clone()))
        } else if let Some(body) = &self.fell {
            Some(Outcome::Fell(body.clone()))
        } else if self.task.success() {
            Some(Outcome::Success)
        } else if self.steps >= self.step_limit() {
            Some(Outcome::Timeout)
        } else {
            None
        }
    }
}

/// Anything that drives an episode: an expert, a baseline, a trained policy.
pub trait Controller {
    /// Whether `act` reads the observation (cameras cost time; experts skip them).
    fn needs_observation(&self) -> bool;
    /// One command per arm for the next control step.
    fn act(&mut self, episode: &Episode, observation: Option<&Observation>) -> Vec<ArmCommand>;
    /// Whether a scripted controller has part of its script still to run: a demo
    /// recorded by [`rollout_through_script`] goes on past a success while it has.
    fn script_left(&self) -> bool {
        false
    }
}

/// The `still` baseline: holds every arm where it started, gripper as it was.
#[derive(Debug, Default)]
pub struct Still {
    hold: Option<Vec<ArmCommand>>,
}

impl Controller for Still {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        self.hold
            .get_or_insert_with(|| {
                let arms = &episode.world().arms;
                arms.iter().map(|a| ArmCommand { target: a.pose, gripper: if a.closed { 1.0 } else { 0.0 } }).collect()
            })
            .clone()
    }
}

/// What a rollout returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Rollout {
    pub outcome: Outcome,
    pub steps: usize,
    /// Progress at the end.
    pub progress: f64,
    /// End-effector poses per step, the initial ones first: `[steps + 1][arms]`.
    pub ee_trajectory: Vec<Vec<Pose>>,
    /// The grips that slipped, in order.
    pub slips: Vec<SlipEvent>,
    /// Actions whose rotation columns were degenerate (parallel or zero), so that the
    /// arm kept its orientation (`sim::arm_row::decode_checked`; a policy's rows only).
    pub degenerate_rotations: usize,
    /// The first step (0: the initial state) at which every arm stood at its laid-out
    /// start, gripper open ([`Episode::at_laid_out_start`]); `None` if none did. In NPO
    /// it says whether the way to the cell was made; in T and NP it is 0.
    pub reached_start: Option<usize>,
}

/// How close to its laid-out start an arm counts as there ([`Episode::at_laid_out_start`]):
/// within the grasp region's reach (m) and this turn (rad).
pub const AT_START_METRES: f64 = 0.02;
pub const AT_START_RADIANS: f64 = 15.0 * std::f64::consts::PI / 180.0;

/// Runs `controller` until the episode ends; `on_step` sees each observation (taken
/// when the controller needs one or `observe` asks for it) and the commands that
/// followed it.
pub fn rollout(
    episode: &mut Episode,
    controller: &mut dyn Controller,
    observe: bool,
    on_step: impl FnMut(&Episode, Option<&Observation>, &[ArmCommand]),
) -> Rollout {
    run(episode, controller, observe, false, on_step)
}

/// [`rollout`], going on past a success while the controller has script left
/// ([`Controller::script_left`]) and the step limit allows: a demo that shows the
/// task's whole script rather than stopping at the step its criterion first passed.
pub fn rollout_through_script(
    episode: &mut Episode,
    controller: &mut dyn Controller,
    observe: bool,
    on_step: impl FnMut(&Episode, Option<&Observation>, &[ArmCommand]),
) -> Rollout {
    run(episode, controller, observe, true, on_step)
}

fn run(
    episode: &mut Episode,
    controller: &mut dyn Controller,
    observe: bool,
    through_script: bool,
    mut on_step: impl FnMut(&Episode, Option<&Observation>, &[ArmCommand]),
) -> Rollout {
    let mut ee_trajectory = vec![episode.world().arms.iter().map(|a| a.pose).collect()];
    let mut reached_start = episode.at_laid_out_start().then_some(0);
    let observe = observe || controller.needs_observation();
    let goes_on = |episode: &Episode, controller: &dyn Controller| match episode.outcome() {
        None => true,
        Some(Outcome::Success) => through_script && controller.script_left() && episode.steps < episode.step_limit(),
        Some(_) => false,
    };
    while goes_on(episode, controller) {
        let obs = observe.then(|| episode.observe());
        let commands = controller.act(episode, obs.as_ref());
        on_step(episode, obs.as_ref(), &commands);
        episode.advance(&commands);
        ee_trajectory.push(episode.world().arms.iter().map(|a| a.pose).collect());
        reached_start = reached_start.or(episode.at_laid_out_start().then_some(episode.steps));
    }
    Rollout {
        outcome: episode.outcome().expect("ended"),
        steps: episode.steps,
        progress: episode.task.progress(),
        ee_trajectory,
        slips: episode.slips.clone(),
        degenerate_rotations: 0,
        reached_start,
    }
}

/// Base seeds (of a cell, of a dataset's demos) stay below this: demo and
/// evaluation seeds shift the base up by 32 bits, so a base of 2³¹ or more would
/// reach the top bit that keeps them apart.
pub const SEED_LIMIT: u64 = 1 << 31;

/// The seed of demonstration episode `i` of a dataset with base seed `base`.
/// Demo seeds have the top bit clear and evaluation seeds have it set, so the
/// two never meet (for bases below 2³¹ and fewer than 2³² episodes).
pub fn demo_seed(base: u64, i: usize) -> u64 {
    (base << 32) + i as u64
}

/// The seed of evaluation episode `i` for base seed `base` (disjoint from every demo seed).
pub fn eval_seed(base: u64, i: usize) -> u64 {
    (1 << 63) | ((base << 32) + i as u64)
}
