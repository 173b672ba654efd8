//! Episodes of random actions on each rigid task (T and NP alternating), and as
//! many that drive the end effector into the table at full speed (200 of each per
//! task in full, see `common::episodes`): no panic, no NaN, no body leaving the world. The watchdog would report any of those as a failure
//! of the simulator; the tests list every report they get. (The garments have their
//! own checks in `cloth_soundness.rs`.)

mod common;

use common::episodes;
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim::se3::Pose;
use sim::seeds::{Purpose, stream};
use sim::world::ArmCommand;
use tasks::{Controller, Episode, Observation, Outcome, Setting, TASKS, make, rollout};

/// Random targets within 5 cm and 0.3 rad of the current pose, random grippers,
/// kept inside a 40 cm box around the task frame's origin. `into_table`: the
/// targets lie 10 cm below the table (the task frame's z = 0) instead, so every
/// command drives the arm down at full speed.
struct RandomActions {
    rng: ChaCha8Rng,
    into_table: bool,
}

impl Controller for RandomActions {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        let world = episode.world();
        world
            .arms
            .iter()
            .map(|arm| {
                let r = &mut self.rng;
                let p = arm.local.translation.vector;
                let (x, y) = (p.x + r.gen_range(-0.05..0.05), p.y + r.gen_range(-0.05..0.05));
                let z = if self.into_table { -0.1 } else { p.z + r.gen_range(-0.05..0.05) };
                let t = Vector3::new(x, y, z).map(|x| x.clamp(-0.4, 0.4));
                let turn = UnitQuaternion::from_scaled_axis(Vector3::from_fn(|_, _| r.gen_range(-0.3..0.3)));
                let local = Pose::from_parts(t.into(), turn * arm.local.rotation);
                ArmCommand { target: world.to_world(&local), gripper: if r.gen_bool(0.3) { 1.0 } else { 0.0 } }
            })
            .collect()
    }
}

/// Episodes of `controller(seed)` on each rigid task, seeds from `first`: every
/// report of the watchdog, and a check that no body escaped unreported.
fn sim_failures(first: u64, controller: impl Fn(u64) -> Box<dyn Controller>) -> Vec<String> {
    let mut reports = Vec::new();
    for task in TASKS.iter().filter(|t| !t.ends_with("_garment")) {
        for i in 0..episodes(200) {
            let setting = if i % 2 == 0 { Setting::T } else { Setting::NP };
            let seed = first + i;
            let mut ep = Episode::new(make(task).unwrap(), setting, seed);
            let mut c = controller(seed);
            let r = rollout(&mut ep, &mut *c, false, |_, _, _| {});
            if let Outcome::SimFailure(f) = &r.outcome {
                reports.push(format!("{task} {setting} seed {seed}: {f}"));
            }
            for (h, body) in ep.world().physics.bodies.iter() {
                let p = ep.world().body_local_pose(h);
                assert!(
                    p.translation.vector.iter().all(|x| x.is_finite()),
                    "{task} seed {seed}: body {h:?} non-finite"
                );
                if body.is_dynamic() {
                    assert!(p.translation.vector.norm() < 3.0, "{task} seed {seed}: a body left the world unreported");
                }
            }
        }
    }
    reports
}

#[test]
fn random_episodes_stay_sound() {
    let reports =
        sim_failures(9_000, |seed| Box::new(RandomActions { rng: stream(seed, Purpose::Expert), into_table: false }));
    assert!(reports.is_empty(), "the watchdog reported {} failures:\n{}", reports.len(), reports.join("\n"));
}

#[test]
fn episodes_driven_into_the_table_stay_sound() {
    let reports =
        sim_failures(19_000, |seed| Box::new(RandomActions { rng: stream(seed, Purpose::Expert), into_table: true }));
    assert!(reports.is_empty(), "the watchdog reported {} failures:\n{}", reports.len(), reports.join("\n"));
}
