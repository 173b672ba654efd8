//! A Rapier world laid out in a task frame, with kinematic end effectors and the
//! attachment grasp.
//!
//! - The task frame `F` (a pose in the world) carries the whole work cell: the
//!   scene is built from poses in `F`, and gravity is `F`'s −z. Moving `F` by `g`
//!   moves everything, gravity included, as if the cell were remounted. Rapier
//!   therefore simulates in task coordinates (gravity −z always): the physics of a
//!   moved cell is then the same computation, not merely the same up to f32
//!   rounding in rotated coordinates, which contact-rich pushing would amplify
//!   into different trajectories. World coordinates are what the outside sees:
//!   commands, arm poses, body poses and the cameras' rays.
//! - Control runs at [`CONTROL_HZ`]; physics at `physics_hz` (default 200 Hz), a
//!   whole number of substeps per control step.
//! - An end effector is a kinematic body. Each control step it moves from its pose
//!   toward the commanded target along the straight line in position and the
//!   geodesic in rotation, at most `linear · T` metres and `angular · T` radians
//!   (both scaled by one factor, so the path stays the same); the limits are norms,
//!   hence invariant under any change of frame.
//! - Grasping is an attachment: when the gripper command crosses 0.5 upwards, the
//!   graspable whose grasp point lies in the gripper's grasp region (a box in the
//!   gripper frame), with its grasp axis within an angle of the gripper's z axis,
//!   is attached by a fixed joint at the current relative pose; opening removes the
//!   joint. Closing anywhere else grasps nothing.
//! - An end effector with a collider (a pusher, a fingertip) stops at fixed
//!   geometry: before each substep its collider is swept along the substep's motion,
//!   and where it would enter a fixed body, or press a dynamic body against one
//!   inside that contact's friction cone (the body could not slide away, so a
//!   kinematic arm would squeeze it through), the arm stops 0.1 mm short and holds
//!   for the rest of the control period. A real arm's force limit does the same;
//!   Rapier's kinematic bodies have none, and a body squeezed between one and the
//!   table is flung out at tens of m/s. An arm without a collider touches nothing
//!   (grippers act through the attachment grasp; the calligraphy brush through its
//!   ink law) and is not stopped.
//! - A grip that lets go on its own (a cloth grip that would overstretch the cloth,
//!   see `cloth`) is a slip ([`World::slip`]): the gripper reads open from then on,
//!   and closing it again grasps anew.
//! - Dynamic and kinematic bodies are created unable to sleep, so a body the robot
//!   touches never stays frozen; contact recycling is off, so contacts are always
//!   those of the current poses.

use crate::convert::{pose_from_glam, pose_to_glam, vec_from_glam, vec_to_glam};
use crate::se3::{Pose, so3_exp, so3_log};
use nalgebra::{Translation3, Vector3};
use rapier3d::parry::query::ShapeCastOptions;
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, FixedJointBuilder, FrictionModel, ImpulseJointHandle, PhysicsWorld, QueryFilter,
    RigidBodyBuilder, RigidBodyHandle,
};

/// Control steps per second, for every task.
pub const CONTROL_HZ: f64 = 10.0;
/// Gravity's magnitude, along the task frame's −z.
pub const GRAVITY: f64 = 9.81;
/// How far short of fixed geometry (or of a body it would wedge) a stopped arm's collider halts (m):
/// enough that a later motion along the surface does not start in contact.
pub const STOP_MARGIN: f64 = 1e-4;

/// Physical settings shared by the tasks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldConfig {
    /// Physics steps per second; must be a whole multiple of [`CONTROL_HZ`].
    pub physics_hz: f64,
    /// A body farther than this from the task frame's origin has left the world (m).
    pub world_radius: f64,
    /// A body faster than this is exploding (m/s).
    pub max_speed: f64,
    /// Rapier's friction solver. Its default, `Simplified`, adds a "twist" constraint
    /// per contact manifold that all but stops an object sliding flat on a table
    /// from turning; `Coulomb` solves one friction cone per contact point, so an
    /// off-centre push turns a pushed object as it would on a real table.
    pub friction: FrictionModel,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self { physics_hz: 200.0, world_radius: 3.0, max_speed: 20.0, friction: FrictionModel::Simplified }
    }
}

/// How far below the task frame's origin (m) a dynamic body has fallen off the work
/// surface ([`World::fallen`]): a body falls there in 0.45 s, at 4.4 m/s.
pub const FALL_DEPTH: f64 = 1.0;

/// The most an end effector moves per second, as norms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedLimits {
    /// m/s
    pub linear: f64,
    /// rad/s
    pub angular: f64,
}

/// Where, in the gripper frame, a grasp point must lie for a closing gripper to hold it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspRegion {
    /// Half extents of a box centred on the gripper origin (m).
    pub half_extents: Vector3<f64>,
    /// Largest angle between the gripper's z axis and the graspable's axis (rad).
    pub max_axis_angle: f64,
}

/// Something a gripper can hold.
#[derive(Debug, Clone, PartialEq)]
pub struct Graspable {
    pub body: RigidBodyHandle,
    /// The grasp point, in the body's frame.
    pub point: Vector3<f64>,
    /// The direction, in the body's frame, that the gripper's z axis must point along.
    pub axis: Vector3<f64>,
}

/// A kinematic end effector with a parallel gripper.
#[derive(Debug, Clone)]
pub struct EndEffector {
    pub body: RigidBodyHandle,
    /// Its collider, if it has one: what touches the scene and stops at fixed geometry.
    pub collider: Option<ColliderHandle>,
    /// The current pose in the world, in f64 (`frame · local`).
    pub pose: Pose,
    /// The current pose in the task frame, the one that moves (Rapier holds an f32 copy).
    pub local: Pose,
    pub limits: SpeedLimits,
    pub region: GraspRegion,
    /// Whether the gripper is closed.
    pub closed: bool,
    /// The attachment joint and the index of the held graspable.
    pub held: Option<(ImpulseJointHandle, usize)>,
    period_start: Pose,
    period_end: Pose,
}

/// One arm's command for a control step, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmCommand {
    pub target: Pose,
    /// In [0, 1]; closed above 0.5.
    pub gripper: f64,
}

/// Why the watchdog stopped an episode.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimFailure {
    #[error("body '{body}' has a non-finite pose or velocity at t = {time:.2} s")]
    NonFinite { body: String, time: f64 },
    #[error("body '{body}' left the world ({distance:.2} m from the task frame) at t = {time:.2} s")]
    Escaped { body: String, distance: f64, time: f64 },
    #[error("body '{body}' moves at {speed:.1} m/s at t = {time:.2} s")]
    Exploding { body: String, speed: f64, time: f64 },
    #[error("command for arm {arm} is not a finite pose or gripper value")]
    BadCommand { arm: usize },
    #[error("cloth: {0}")]
    Cloth(#[from] crate::cloth::ClothFailure),
}

pub struct World {
    pub physics: PhysicsWorld,
    /// The task frame in the world.
    pub frame: Pose,
    pub config: WorldConfig,
    pub arms: Vec<EndEffector>,
    pub graspables: Vec<Graspable>,
    /// The arms whose grip let go on its own (see [`World::slip`]), in order.
    pub slips: Vec<usize>,
    /// Dynamic bodies and their names, for the watchdog's reports.
    dynamic: Vec<(RigidBodyHandle, String)>,
    substeps: usize,
    substep: usize,
    /// Simulated time (s).
    pub time: f64,
}

impl World {
    /// An empty world in task frame `frame`. Panics if `physics_hz` is not a
    /// positive multiple of the control rate: that is a programming error of a task.
    pub fn new(frame: Pose, config: WorldConfig) -> Self {
        let ratio = config.physics_hz / CONTROL_HZ;
        assert!(ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9, "physics_hz must be a multiple of {CONTROL_HZ}");
        let mut physics = PhysicsWorld::default();
        physics.gravity = vec_to_glam(&Vector3::new(0.0, 0.0, -GRAVITY));
        let params = &mut physics.integration_parameters;
        params.dt = (1.0 / config.physics_hz) as f32;
        // Objects here are about 10 cm: scale Rapier's tolerances (slop 0.5 mm,
        // prediction 2 mm) to them.
        params.length_unit = 0.1;
        // Recycling keeps a pair's contacts frozen until its relative pose drifts
        // past a threshold; a pusher lifted off an object would keep dragging it.
        params.contact_recycling = false;
        params.friction_model = config.friction;
        Self {
            physics,
            frame,
            config,
            arms: Vec::new(),
            graspables: Vec::new(),
            slips: Vec::new(),
            dynamic: Vec::new(),
            substeps: ratio.round() as usize,
            substep: 0,
            time: 0.0,
        }
    }

    /// The world pose of a pose given in the task frame.
    pub fn to_world(&self, local: &Pose) -> Pose {
        self.frame * local
    }

    /// The task-frame pose of a world pose.
    pub fn to_local(&self, world: &Pose) -> Pose {
        self.frame.inverse() * world
    }

    /// A fixed body at `local` (task frame) with one collider.
    pub fn add_fixed(&mut self, local: &Pose, collider: ColliderBuilder) -> (RigidBodyHandle, ColliderHandle) {
        self.physics.insert(RigidBodyBuilder::fixed().pose(pose_to_glam(local)), collider)
    }

    /// A fixed body at `local` (task frame) without colliders, to hang some on.
    pub fn add_fixed_body(&mut self, local: &Pose) -> RigidBodyHandle {
        self.physics.insert_body(RigidBodyBuilder::fixed().pose(pose_to_glam(local)))
    }

    /// A dynamic body at `local` (task frame) with one collider; it never sleeps.
    pub fn add_dynamic(
        &mut self,
        name: &str,
        local: &Pose,
        collider: ColliderBuilder,
    ) -> (RigidBodyHandle, ColliderHandle) {
        let body = RigidBodyBuilder::dynamic().pose(pose_to_glam(local)).can_sleep(false);
        let handles = self.physics.insert(body, collider);
        self.dynamic.push((handles.0, name.to_owned()));
        handles
    }

    /// Another collider on an existing body, at `local` in the body's frame.
    pub fn add_collider(&mut self, body: RigidBodyHandle, local: &Pose, collider: ColliderBuilder) -> ColliderHandle {
        self.physics.insert_collider(collider.position(pose_to_glam(local)), Some(body))
    }

    /// An end effector at `local` (task frame), optionally with a collider (a pusher tip).
    pub fn add_arm(
        &mut self,
        local: &Pose,
        collider: Option<ColliderBuilder>,
        limits: SpeedLimits,
        region: GraspRegion,
    ) -> usize {
        let builder = RigidBodyBuilder::kinematic_position_based().pose(pose_to_glam(local)).can_sleep(false);
        let (body, collider) = match collider {
            Some(c) => {
                let (body, collider) = self.physics.insert(builder, c);
                (body, Some(collider))
            }
            None => (self.physics.insert_body(builder), None),
        };
        let (pose, local) = (self.to_world(local), *local);
        self.arms.push(EndEffector {
            body,
            collider,
            pose,
            local,
            limits,
            region,
            closed: false,
            held: None,
            period_start: local,
            period_end: local,
        });
        self.arms.len() - 1
    }

    /// Moves arm `i` to `local` (task frame) at once, before the first control step:
    /// where a setting starts the arm elsewhere than the task laid it out (NPO). Its
    /// gripper must be open and hold nothing.
    pub fn place_arm(&mut self, i: usize, local: &Pose) {
        let arm = &mut self.arms[i];
        assert!(!arm.closed && arm.held.is_none(), "arm {i} is placed with its gripper open");
        (arm.local, arm.period_start, arm.period_end) = (*local, *local, *local);
        arm.pose = self.frame * local;
        let body = &mut self.physics.bodies[arm.body];
        body.set_position(pose_to_glam(local), true);
        body.set_next_kinematic_position(pose_to_glam(local));
    }

    /// The boxes (task frame, axis-aligned) of every collider an arm could touch: all
    /// but sensors and the arms' own colliders.
    pub fn obstacle_boxes(&self) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        let own: Vec<ColliderHandle> = self.arms.iter().filter_map(|a| a.collider).collect();
        self.physics
            .colliders
            .iter()
            .filter(|(h, c)| !c.is_sensor() && !own.contains(h))
            .map(|(_, c)| {
                let aabb = c.compute_aabb();
                (vec_from_glam(aabb.mins), vec_from_glam(aabb.maxs))
            })
            .collect()
    }

    pub fn add_graspable(&mut self, graspable: Graspable) {
        self.graspables.push(graspable);
    }

    /// The world pose of a body, in f64.
    pub fn body_pose(&self, body: RigidBodyHandle) -> Pose {
        self.frame * self.body_local_pose(body)
    }

    /// The task-frame pose of a body (Rapier's coordinates).
    pub fn body_local_pose(&self, body: RigidBodyHandle) -> Pose {
        pose_from_glam(self.physics.bodies[body].position())
    }

    /// Substeps per control step.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// Starts a control step: fixes each arm's motion for the period and opens or
    /// closes grippers (grasping or releasing). `commands` has one entry per arm.
    pub fn begin_control(&mut self, commands: &[ArmCommand]) -> Result<(), SimFailure> {
        assert_eq!(commands.len(), self.arms.len(), "one command per arm");
        let period = 1.0 / CONTROL_HZ;
        for (i, cmd) in commands.iter().enumerate() {
            let finite = cmd.gripper.is_finite()
                && cmd.target.translation.vector.iter().all(|x| x.is_finite())
                && cmd.target.rotation.coords.iter().all(|x| x.is_finite());
            if !finite {
                return Err(SimFailure::BadCommand { arm: i });
            }
            let target = self.frame.inverse() * cmd.target;
            let arm = &mut self.arms[i];
            let start = arm.local;
            let d = target.translation.vector - start.translation.vector;
            let w = so3_log(&(start.rotation.inverse() * target.rotation));
            let mut s: f64 = 1.0;
            if d.norm() > 0.0 {
                s = s.min(arm.limits.linear * period / d.norm());
            }
            if w.norm() > 0.0 {
                s = s.min(arm.limits.angular * period / w.norm());
            }
            arm.period_start = start;
            arm.period_end = Pose::from_parts(
                Translation3::from(start.translation.vector + d * s),
                start.rotation * so3_exp(&(w * s)),
            );
            let close = cmd.gripper > 0.5;
            if close && !arm.closed {
                arm.closed = true;
                self.try_grasp(i);
            } else if !close && arm.closed {
                self.open(i);
            }
        }
        self.substep = 0;
        Ok(())
    }

    /// Opens arm `i`'s gripper, releasing what it holds.
    fn open(&mut self, i: usize) {
        let arm = &mut self.arms[i];
        arm.closed = false;
        if let Some((joint, _)) = arm.held.take() {
            self.physics.remove_impulse_joint(joint);
        }
    }

    /// Arm `i`'s grip lets go without a command: its gripper reads open from now on
    /// (a later closing command grasps anew), and the slip is recorded.
    pub fn slip(&mut self, i: usize) {
        self.open(i);
        self.slips.push(i);
    }

    /// The graspable (index) that arm `i` would hold if it closed now.
    pub fn grasp_candidate(&self, i: usize) -> Option<usize> {
        let arm = &self.arms[i];
        let ee_z = arm.local.rotation * Vector3::z();
        let taken: Vec<usize> = self.arms.iter().filter_map(|a| a.held.map(|(_, g)| g)).collect();
        let mut best: Option<(usize, f64)> = None;
        for (gi, g) in self.graspables.iter().enumerate() {
            if taken.contains(&gi) {
                continue;
            }
            let body = self.body_local_pose(g.body);
            let local = arm.local.inverse_transform_point(&(body * nalgebra::Point3::from(g.point))).coords;
            let inside = (0..3).all(|k| local[k].abs() <= arm.region.half_extents[k]);
            let angle = ee_z.angle(&(body.rotation * g.axis));
            if inside && angle <= arm.region.max_axis_angle && best.is_none_or(|(_, d)| local.norm() < d) {
                best = Some((gi, local.norm()));
            }
        }
        best.map(|(gi, _)| gi)
    }

    fn try_grasp(&mut self, i: usize) {
        let Some(gi) = self.grasp_candidate(i) else { return };
        let arm_pose = self.arms[i].local;
        let body = self.graspables[gi].body;
        let relative = self.body_local_pose(body).inverse() * arm_pose;
        let joint = FixedJointBuilder::new()
            .local_frame1(pose_to_glam(&Pose::identity()))
            .local_frame2(pose_to_glam(&relative));
        let handle = self.physics.insert_impulse_joint(self.arms[i].body, body, joint);
        self.arms[i].held = Some((handle, gi));
    }

    /// One physics step: arms advance along their period's path (an arm whose
    /// collider is blocked stops short and holds for the rest of the period), then
    /// Rapier steps.
    pub fn substep(&mut self) {
        self.substep = (self.substep + 1).min(self.substeps);
        let f = self.substep as f64 / self.substeps as f64;
        for i in 0..self.arms.len() {
            let arm = &self.arms[i];
            let (a, b) = (arm.period_start, arm.period_end);
            let w = so3_log(&(a.rotation.inverse() * b.rotation));
            let t = a.translation.vector + (b.translation.vector - a.translation.vector) * f;
            let mut next = Pose::from_parts(Translation3::from(t), a.rotation * so3_exp(&(w * f)));
            if let Some(s) = self.blocked(i, &next) {
                let now = self.arms[i].local;
                let t = now.translation.vector + (next.translation.vector - now.translation.vector) * s;
                next = Pose::from_parts(Translation3::from(t), now.rotation.slerp(&next.rotation, s));
                let arm = &mut self.arms[i];
                (arm.period_start, arm.period_end) = (next, next);
            }
            let arm = &mut self.arms[i];
            arm.local = next;
            arm.pose = self.frame * arm.local;
            self.physics.bodies[arm.body].set_next_kinematic_position(pose_to_glam(&arm.local));
        }
        self.physics.step();
        self.time += 1.0 / self.config.physics_hz;
    }

    /// The fraction of the way from its current pose to `next` that arm `i` may go
    /// this substep, when its collider would enter fixed geometry or wedge a dynamic
    /// body against it on the way; `None` when nothing stops it. The sweep is
    /// linear at the current orientation (exact for a ball; a substep turns an arm
    /// by at most 0.02 rad).
    fn blocked(&self, i: usize, next: &Pose) -> Option<f64> {
        let arm = &self.arms[i];
        let collider = &self.physics.colliders[arm.collider?];
        let motion = next.translation.vector - arm.local.translation.vector;
        let length = motion.norm();
        if length == 0.0 {
            return None;
        }
        let options = ShapeCastOptions {
            max_time_of_impact: 1.0,
            target_distance: 0.0,
            stop_at_penetration: false,
            compute_impact_geometry_on_penetration: true,
        };
        let cast = |filter: QueryFilter| {
            self.physics.cast_shape(collider.position(), vec_to_glam(&motion), collider.shape(), options, filter)
        };
        let fixed = cast(QueryFilter::only_fixed().exclude_sensors()).map(|(_, hit)| hit.time_of_impact);
        // The hit collider's outward normal points back at the arm: the push is against it.
        let wedged = cast(QueryFilter::only_dynamic().exclude_sensors())
            .filter(|(c, hit)| self.wedged(*c, &-vec_from_glam(hit.normal1)))
            .map(|(_, hit)| hit.time_of_impact);
        let toi = match (fixed, wedged) {
            (Some(a), Some(b)) => a.min(b),
            (a, b) => a.or(b)?,
        } as f64;
        Some((toi - STOP_MARGIN / length).max(0.0))
    }

    /// Whether pushing the body of collider `c` along `push` (task frame) drives it
    /// into fixed geometry it touches, within that contact's friction cone: the body
    /// can then neither move nor slide away.
    fn wedged(&self, c: ColliderHandle, push: &Vector3<f64>) -> bool {
        let (colliders, bodies) = (&self.physics.colliders, &self.physics.bodies);
        let Some(body) = colliders[c].parent() else { return false };
        let push = push.normalize();
        bodies[body].colliders().iter().any(|&own| {
            self.physics.contact_pairs_with(own).any(|pair| {
                let other = if pair.collider1 == own { pair.collider2 } else { pair.collider1 };
                let fixed = colliders[other].parent().is_none_or(|b| bodies[b].is_fixed());
                fixed
                    && !colliders[other].is_sensor()
                    && pair.manifolds().iter().filter(|m| !m.data.solver_contacts.is_empty()).any(|m| {
                        // The manifold's normal points from collider1 to collider2; the support
                        // pushes the body away from the fixed one.
                        let n = vec_from_glam(m.data.normal);
                        let support = if pair.collider1 == own { -n } else { n };
                        let mu = m.data.friction as f64;
                        -push.dot(&support) >= 1.0 / (1.0 + mu * mu).sqrt()
                    })
            })
        })
    }

    /// A whole control step: [`begin_control`](Self::begin_control), all substeps
    /// (calling `after_substep` after each), then the watchdog.
    pub fn step_control(
        &mut self,
        commands: &[ArmCommand],
        mut after_substep: impl FnMut(&mut World),
    ) -> Result<(), SimFailure> {
        self.begin_control(commands)?;
        for _ in 0..self.substeps {
            self.substep();
            after_substep(self);
        }
        self.watchdog()
    }

    /// The first dynamic body more than [`FALL_DEPTH`] below the task frame's origin:
    /// it has fallen off the work surface (every task's is at z ≈ 0, gravity is −z), a
    /// failure of the policy, not of the simulator, caught before it leaves the world.
    pub fn fallen(&self) -> Option<&str> {
        self.dynamic
            .iter()
            .find(|(handle, _)| (self.physics.bodies[*handle].translation().z as f64) < -FALL_DEPTH)
            .map(|(_, name)| name.as_str())
    }

    /// Fails when a dynamic body is non-finite, has left the world or moves
    /// implausibly fast: the episode is then a failure of the simulator, not of the policy.
    pub fn watchdog(&self) -> Result<(), SimFailure> {
        for (handle, name) in &self.dynamic {
            let body = &self.physics.bodies[*handle];
            let p = vec_from_glam(body.translation());
            let v = vec_from_glam(body.linvel());
            let time = self.time;
            if !(p.iter().chain(v.iter()).all(|x| x.is_finite()) && body.rotation().is_finite()) {
                return Err(SimFailure::NonFinite { body: name.clone(), time });
            }
            let distance = p.norm(); // task coordinates: from the frame's origin
            if distance > self.config.world_radius {
                return Err(SimFailure::Escaped { body: name.clone(), distance, time });
            }
            if v.norm() > self.config.max_speed {
                return Err(SimFailure::Exploding { body: name.clone(), speed: v.norm(), time });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert::vec_to_glam;
    use crate::se3::{exp, geodesic_distance};
    use nalgebra::Vector6;

    fn limits() -> SpeedLimits {
        SpeedLimits { linear: 0.2, angular: 1.0 }
    }

    fn region() -> GraspRegion {
        GraspRegion { half_extents: Vector3::new(0.01, 0.02, 0.01), max_axis_angle: 0.3 }
    }

    #[test]
    fn arm_moves_at_most_its_speed_limit_and_reaches_a_near_target() {
        let mut world = World::new(Pose::identity(), WorldConfig::default());
        world.add_arm(&Pose::identity(), None, limits(), region());
        let far = exp(&Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 2.0));
        world.step_control(&[ArmCommand { target: far, gripper: 0.0 }], |_| {}).unwrap();
        let moved = world.arms[0].pose.translation.vector.norm();
        let turned = world.arms[0].pose.rotation.angle();
        // The binding limit is the linear one (1 m at 0.2 m/s vs 2 rad at 1 rad/s).
        assert!((moved - 0.02).abs() < 1e-9 && turned <= 0.1 + 1e-9, "moved {moved}, turned {turned}");
        let near = Pose::translation(0.025, 0.0, 0.0);
        world.step_control(&[ArmCommand { target: near, gripper: 0.0 }], |_| {}).unwrap();
        world.step_control(&[ArmCommand { target: near, gripper: 0.0 }], |_| {}).unwrap();
        assert!(geodesic_distance(&world.arms[0].pose, &near) < 1e-9);
    }

    #[test]
    fn a_placed_arm_starts_where_placed_and_its_obstacles_leave_out_its_own_collider() {
        let frame = exp(&Vector6::new(0.1, 0.2, 0.3, 1.0, -0.5, 2.0));
        let mut world = World::new(frame, WorldConfig::default());
        world.add_fixed(&Pose::translation(0.0, 0.0, -0.01), ColliderBuilder::cuboid(0.5, 0.5, 0.01));
        world.add_arm(&Pose::translation(0.0, 0.0, 0.2), Some(ColliderBuilder::ball(0.01)), limits(), region());
        let there = Pose::translation(0.3, -0.1, 0.4);
        world.place_arm(0, &there);
        assert!(geodesic_distance(&world.arms[0].pose, &(frame * there)) < 1e-12);
        let hold = world.arms[0].pose;
        world.step_control(&[ArmCommand { target: hold, gripper: 0.0 }], |_| {}).unwrap();
        assert!(geodesic_distance(&world.arms[0].local, &there) < 1e-9);
        let body = pose_from_glam(world.physics.bodies[world.arms[0].body].position());
        assert!(geodesic_distance(&body, &there) < 1e-6, "Rapier's body moved with it");
        let boxes = world.obstacle_boxes();
        assert_eq!(boxes.len(), 1, "the table only");
        assert!((boxes[0].1 - Vector3::new(0.5, 0.5, 0.0)).norm() < 1e-6);
    }

    #[test]
    fn a_body_falls_along_the_task_frames_minus_z() {
        let frame = exp(&Vector6::new(0.1, 0.2, 0.3, 1.0, -0.5, 2.0));
        let mut world = World::new(frame, WorldConfig::default());
        let (ball, _) = world.add_dynamic("ball", &Pose::identity(), ColliderBuilder::ball(0.02));
        for _ in 0..5 {
            world.step_control(&[], |_| {}).unwrap();
        }
        let local = world.body_local_pose(ball).translation.vector;
        let fall = 0.5 * GRAVITY * 0.25; // ½ g t² after 0.5 s
        assert!((local.z + fall).abs() < 0.01 * fall && local.xy().norm() < 1e-4, "{local:?}");
    }

    #[test]
    fn a_body_pushed_off_the_table_has_fallen_a_metre_down_before_it_leaves_the_world() {
        let frame = exp(&Vector6::new(0.1, 0.2, 0.3, 1.0, -0.5, 2.0));
        let mut world = World::new(frame, WorldConfig::default());
        world.add_fixed(&Pose::translation(0.0, 0.0, -0.01), ColliderBuilder::cuboid(0.3, 0.3, 0.01));
        let on =
            world.add_dynamic("on", &Pose::translation(0.0, 0.0, 0.02), ColliderBuilder::cuboid(0.02, 0.02, 0.02)).0;
        world.add_dynamic("off", &Pose::translation(0.35, 0.0, 0.02), ColliderBuilder::cuboid(0.02, 0.02, 0.02));
        let mut fell_at = None;
        for step in 1..=6 {
            world.step_control(&[], |_| {}).unwrap();
            if fell_at.is_none() && world.fallen().is_some() {
                fell_at = Some(step);
            }
        }
        // 1.02 m of free fall takes 0.456 s: during the fifth control step of 0.1 s.
        assert_eq!((fell_at, world.fallen()), (Some(5), Some("off")));
        assert!(world.body_local_pose(on).translation.z > 0.0, "the body on the table stays");
        assert!(world.watchdog().is_ok(), "a fall is no simulator failure");
    }

    #[test]
    fn closing_inside_the_region_grasps_and_outside_misses() {
        let mut world = World::new(Pose::identity(), WorldConfig::default());
        world.add_fixed(&Pose::translation(0.0, 0.0, -0.01), ColliderBuilder::cuboid(0.5, 0.5, 0.01));
        let (cube, _) =
            world.add_dynamic("cube", &Pose::translation(0.0, 0.0, 0.02), ColliderBuilder::cuboid(0.02, 0.02, 0.02));
        world.add_graspable(Graspable { body: cube, point: Vector3::zeros(), axis: Vector3::z() });
        world.add_arm(&Pose::translation(0.05, 0.0, 0.02), None, limits(), region());
        let aside = world.arms[0].pose;
        world.step_control(&[ArmCommand { target: aside, gripper: 1.0 }], |_| {}).unwrap();
        assert!(world.arms[0].held.is_none(), "5 cm away is outside the region");
        world.step_control(&[ArmCommand { target: aside, gripper: 0.0 }], |_| {}).unwrap();
        let at_cube = Pose::translation(0.0, 0.0, 0.02);
        for _ in 0..4 {
            world.step_control(&[ArmCommand { target: at_cube, gripper: 0.0 }], |_| {}).unwrap();
        }
        world.step_control(&[ArmCommand { target: at_cube, gripper: 1.0 }], |_| {}).unwrap();
        assert!(world.arms[0].held.is_some());
        let lift = Pose::translation(0.0, 0.0, 0.1);
        for _ in 0..10 {
            world.step_control(&[ArmCommand { target: lift, gripper: 1.0 }], |_| {}).unwrap();
        }
        let gap = (world.body_pose(cube).translation.vector - world.arms[0].pose.translation.vector).norm();
        assert!(gap < 0.005, "the held cube follows the gripper (gap {gap})");
        world.step_control(&[ArmCommand { target: lift, gripper: 0.0 }], |_| {}).unwrap();
        assert!(world.arms[0].held.is_none());
    }

    /// The corners of a 2 cm thick prism of 12 cm sides centred at its body's origin.
    fn prism_hull() -> Vec<rapier3d::math::Vector> {
        let r = 0.12 / 3f64.sqrt();
        [90.0f64, 210.0, 330.0]
            .iter()
            .flat_map(|deg| {
                [-0.01, 0.01]
                    .map(|z| vec_to_glam(&Vector3::new(r * deg.to_radians().cos(), r * deg.to_radians().sin(), z)))
            })
            .collect()
    }

    /// A table (top at z = 0), a 2 cm prism of 12 cm sides lying on it at the origin, and a
    /// frictionless ball pusher of radius 8 mm at `pusher` (the `rotate_triangle` scene).
    fn table_prism_pusher(pusher: Vector3<f64>) -> (World, RigidBodyHandle) {
        let mut world = World::new(Pose::identity(), WorldConfig::default());
        world.add_fixed(&Pose::translation(0.0, 0.0, -0.01), ColliderBuilder::cuboid(0.3, 0.3, 0.01).friction(0.4));
        let prism = ColliderBuilder::convex_hull(&prism_hull()).unwrap().density(500.0).friction(0.4);
        let (body, _) = world.add_dynamic("prism", &Pose::translation(0.0, 0.0, 0.01), prism);
        world.add_arm(
            &Pose::translation(pusher.x, pusher.y, pusher.z),
            Some(ColliderBuilder::ball(0.008).friction(0.0)),
            SpeedLimits { linear: 0.25, angular: 1.5 },
            region(),
        );
        (world, body)
    }

    fn drive(world: &mut World, (x, y, z): (f64, f64, f64), steps: usize) -> Result<(), SimFailure> {
        for _ in 0..steps {
            world.step_control(&[ArmCommand { target: Pose::translation(x, y, z), gripper: 0.0 }], |_| {})?;
        }
        Ok(())
    }

    #[test]
    fn an_arm_driven_into_the_table_stops_at_its_surface_and_slides_along_it() {
        let (mut world, _) = table_prism_pusher(Vector3::new(0.2, 0.0, 0.05));
        drive(&mut world, (0.2, 0.0, -0.1), 10).unwrap(); // 1 s at 0.25 m/s: 10 cm down, 5 cm of table
        let z = world.arms[0].pose.translation.z;
        assert!((z - (0.008 + STOP_MARGIN)).abs() < 2e-5, "the ball's centre stops one radius up, at {z} m");
        // Along the table (a motion that does not enter it) the arm moves freely again.
        drive(&mut world, (0.25, 0.0, z), 3).unwrap();
        let p = world.arms[0].pose.translation.vector;
        assert!((p - Vector3::new(0.25, 0.0, z)).norm() < 1e-9, "slid to {p:?}");
        drive(&mut world, (0.25, 0.0, 0.1), 5).unwrap();
        assert!((world.arms[0].pose.translation.z - 0.1).abs() < 1e-9, "and lifts off");
    }

    /// Regression: a kinematic pusher driven down onto a prism lying on the table squeezed it
    /// through the table and flung it out of the world (`equibot` on `rotate_triangle`).
    #[test]
    fn a_pusher_driven_into_the_table_through_a_prism_stops_on_the_prism() {
        let (mut world, prism) = table_prism_pusher(Vector3::new(0.005, 0.0, 0.06));
        let before = world.body_pose(prism);
        drive(&mut world, (0.005, 0.0, -0.05), 20).expect("the prism is not squeezed out");
        let after = world.body_pose(prism);
        let moved = (after.translation.vector - before.translation.vector).norm();
        let speed = world.physics.bodies[prism].linvel().length();
        assert!(moved < 1e-3 && speed < 1e-2, "the prism moved {moved} m and moves at {speed} m/s");
        let gap = world.arms[0].pose.translation.z - 0.008 - 0.02;
        assert!(gap.abs() < 1e-3, "the ball rests on the prism's top ({gap} m off)");
        // A push from the side is not a squeeze: the prism slides.
        drive(&mut world, (0.005, 0.0, 0.035), 2).unwrap();
        drive(&mut world, (-0.1, 0.0, 0.035), 5).unwrap();
        drive(&mut world, (-0.1, 0.0, 0.01), 2).unwrap();
        drive(&mut world, (0.0, 0.0, 0.01), 6).unwrap();
        let pushed = world.body_pose(prism).translation.x - after.translation.x;
        assert!(pushed > 0.02, "pushed {pushed} m");
    }

    /// Regression: with Rapier's default tolerances (contact recycling within 5 cm), a pusher lifted 2.5 cm off a
    /// pushed prism kept its stale contact and dragged the prism along as it travelled.
    #[test]
    fn a_pusher_lifted_off_a_body_no_longer_drags_it() {
        let mut world = World::new(Pose::identity(), WorldConfig::default());
        world.add_fixed(&Pose::translation(0.0, 0.0, -0.01), ColliderBuilder::cuboid(0.3, 0.3, 0.01).friction(0.4));
        let prism = ColliderBuilder::convex_hull(&prism_hull()).unwrap().density(500.0);
        let (body, _) = world.add_dynamic("prism", &Pose::translation(0.0, 0.0, 0.01), prism);
        world.add_arm(
            &Pose::translation(-0.1, 0.0, 0.01),
            Some(ColliderBuilder::ball(0.008)),
            SpeedLimits { linear: 0.25, angular: 1.5 },
            region(),
        );
        drive(&mut world, (-0.03, 0.0, 0.01), 4).unwrap(); // push the prism about 2 cm
        drive(&mut world, (-0.03, 0.0, 0.045), 2).unwrap(); // lift clear of its top
        let before = world.body_pose(body).translation.vector;
        drive(&mut world, (0.1, 0.05, 0.045), 8).unwrap(); // travel over it
        let moved = (world.body_pose(body).translation.vector - before).norm();
        assert!(moved < 1e-4, "the prism moved {moved} m under a pusher 1.7 cm above it");
    }
}
