//! The cloth tasks: random picker motions never trip the watchdog; grips carried
//! apart slip instead of tearing the cloth; the NP observation of a garment is the T
//! observation moved by `g` when the initial deformation is the same (up to camera
//! sampling).

mod common;

use common::episodes;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use sim::se3::Pose;
use sim::seeds::{Purpose, stream};
use sim::world::ArmCommand;
use tasks::frame::{sample_np_transform, sample_t};
use tasks::{Controller, Episode, Observation, Outcome, Setting, make};

/// Random picker motions: targets within 8 cm of the current position, inside a
/// 40 cm box over the table, grippers toggled at random.
struct RandomPickers(ChaCha8Rng);

impl Controller for RandomPickers {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        let world = episode.world();
        world
            .arms
            .iter()
            .map(|arm| {
                let r = &mut self.0;
                let step = Vector3::from_fn(|_, _| r.gen_range(-0.08..0.08));
                let mut t = arm.local.translation.vector + step;
                t.x = t.x.clamp(-0.4, 0.4);
                t.y = t.y.clamp(-0.4, 0.4);
                t.z = t.z.clamp(0.0, 0.5);
                let local = Pose::from_parts(t.into(), arm.local.rotation);
                ArmCommand { target: world.to_world(&local), gripper: if r.gen_bool(0.5) { 1.0 } else { 0.0 } }
            })
            .collect()
    }
}

/// Steps per random episode.
const RANDOM_STEPS: usize = 10;

/// Random picker episodes (500 in full), the garments and settings alternating.
#[test]
fn random_picker_episodes_never_trip_the_watchdog() {
    let n = episodes(500);
    let reports: Vec<String> = (0..n)
        .into_par_iter()
        .filter_map(|i| {
            let task = if i % 2 == 0 { "fold_garment" } else { "fling_garment" };
            let setting = if i % 4 < 2 { Setting::T } else { Setting::NP };
            let seed = 50_000 + i;
            let mut ep = Episode::new(make(task).unwrap(), setting, seed);
            let mut c = RandomPickers(stream(seed, Purpose::Expert));
            // Cut each episode short: RANDOM_STEPS steps are plenty to break a cloth.
            while ep.outcome().is_none() && ep.steps < RANDOM_STEPS {
                let cmd = c.act(&ep, None);
                ep.step(&cmd);
            }
            match ep.outcome() {
                Some(Outcome::SimFailure(f)) => Some(format!("{task} {setting} seed {seed} step {}: {f}", ep.steps)),
                _ => None,
            }
        })
        .collect();
    assert!(reports.is_empty(), "the watchdog tripped in {} of {n} episodes:\n{}", reports.len(), reports.join("\n"));
}

/// Both grippers close on random particles, then pull them apart (by 0.2–1 m more,
/// along a random horizontal direction, lifting up to 30 cm) at full speed.
struct GraspAndPull {
    rng: ChaCha8Rng,
    /// Per arm: the particle it goes for, and where it pulls to (task frame).
    plan: Option<Vec<(usize, Vector3<f64>)>>,
    grasped_at: Option<usize>,
}

/// Control steps the arms get to reach their particles before they close anyway.
const REACH_STEPS: usize = 12;
/// Control steps of pulling.
const PULL_STEPS: usize = 20;

impl Controller for GraspAndPull {
    fn needs_observation(&self) -> bool {
        false
    }

    fn act(&mut self, episode: &Episode, _: Option<&Observation>) -> Vec<ArmCommand> {
        let world = episode.world();
        let cloth = episode.task.cloth().expect("a garment");
        let at = |i: usize| cloth.x[i].map(|c| c as f64);
        let rng = &mut self.rng;
        let plan = self.plan.get_or_insert_with(|| {
            let (a, b) = (rng.gen_range(0..cloth.len()), rng.gen_range(0..cloth.len()));
            let dir = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.0).normalize();
            let (apart, lift) = (rng.gen_range(0.2..1.0), rng.gen_range(0.0..0.3));
            let up = Vector3::z() * lift;
            vec![(a, at(a) + dir * (0.5 * apart) + up), (b, at(b) - dir * (0.5 * apart) + up)]
        });
        let arrived = world
            .arms
            .iter()
            .zip(plan.iter())
            .all(|(arm, (i, _))| (arm.local.translation.vector - (at(*i) + Vector3::z() * 0.004)).norm() < 0.005);
        if self.grasped_at.is_none() && (arrived || episode.steps >= REACH_STEPS) {
            self.grasped_at = Some(episode.steps);
        }
        world
            .arms
            .iter()
            .zip(plan.iter())
            .map(|(arm, (i, pull))| {
                let (target, gripper) = match self.grasped_at {
                    None => (at(*i) + Vector3::z() * 0.004, 0.0),
                    Some(s) if s == episode.steps => (arm.local.translation.vector, 1.0),
                    Some(_) => (*pull, 1.0),
                };
                let local = Pose::from_parts(target.into(), arm.local.rotation);
                ArmCommand { target: world.to_world(&local), gripper }
            })
            .collect()
    }
}

/// Grips carried apart (200 episodes per garment in full): the grips slip instead
/// of stretching the cloth (no failure, no seam held taut past the slip ratio), and
/// most of them do slip.
#[test]
fn grips_pulled_apart_slip_and_never_break_the_cloth() {
    let n = episodes(400);
    let results: Vec<(String, Option<String>, usize, f64)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let task = if i % 2 == 0 { "fold_garment" } else { "fling_garment" };
            let setting = if i % 4 < 2 { Setting::T } else { Setting::NP };
            let seed = 60_000 + i;
            let mut ep = Episode::new(make(task).unwrap(), setting, seed);
            let mut c = GraspAndPull { rng: stream(seed, Purpose::Expert), plan: None, grasped_at: None };
            let (mut taut, mut worst) = (None, 0.0f64);
            while ep.outcome().is_none() && c.grasped_at.is_none_or(|s| ep.steps < s + PULL_STEPS) {
                let cmd = c.act(&ep, None);
                ep.step(&cmd);
                let cloth = ep.task.cloth().unwrap();
                worst = worst.max(cloth.max_stretch().0);
                let (grip, seam) = (cloth.grip_stretch().unwrap_or(0.0), cloth.seam_stretch().unwrap_or(0.0));
                if grip > 1.0 && seam > cloth.params.slip_stretch + 0.05 && taut.is_none() {
                    taut = Some(format!("step {}: grips at {grip:.3} of their reach, seam at {seam:.3}", ep.steps));
                }
            }
            let failure = match ep.outcome() {
                Some(Outcome::SimFailure(f)) => Some(format!("step {}: {f}", ep.steps)),
                _ => taut,
            };
            (format!("{task} {setting} seed {seed}"), failure, ep.slips.len(), worst)
        })
        .collect();
    let failed: Vec<String> = results.iter().filter_map(|(e, f, ..)| f.as_ref().map(|f| format!("{e}: {f}"))).collect();
    let slipped = results.iter().filter(|r| r.2 > 0).count();
    let worst = results.iter().map(|r| r.3).fold(0.0, f64::max);
    println!("{slipped} of {n} episodes slipped; the most stretched spring reached {worst:.2}× its rest length");
    assert!(failed.is_empty(), "{} of {n} episodes broke:\n{}", failed.len(), failed.join("\n"));
    assert!(2 * slipped as u64 >= n, "only {slipped} of {n} pulls slipped");
}

/// Mean distance from each point of `a` to the nearest point of `b`.
fn directed_chamfer(a: &[[f32; 6]], b: &[[f32; 6]]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)) as f64)
                .fold(f64::MAX, f64::min)
                .sqrt()
        })
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn the_np_observation_is_the_t_observation_moved() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    for task in ["fold_garment", "fling_garment"] {
        let frame = sample_t(&mut rng);
        let g = sample_np_transform(&mut rng);
        let mut a = Episode::in_frame(make(task).unwrap(), frame, 5);
        let mut b = Episode::in_frame(make(task).unwrap(), g * frame, 5);
        // The same local deformation: the cloth's particles in the world agree exactly.
        let (wa, wb) = (a.world(), b.world());
        let arm_gap = (g * wa.arms[0].pose).translation.vector - wb.arms[0].pose.translation.vector;
        assert!(arm_gap.norm() < 1e-9);
        let (oa, ob) = (a.observe(), b.observe());
        let moved: Vec<[f32; 6]> = oa
            .cloud
            .iter()
            .map(|p| {
                let q = g * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [q.x as f32, q.y as f32, q.z as f32, p[3], p[4], p[5]]
            })
            .collect();
        // Up to camera sampling: 1024 points over the garment lie about 1 cm apart.
        let d = 0.5 * (directed_chamfer(&moved, &ob.cloud) + directed_chamfer(&ob.cloud, &moved));
        println!("{task}: chamfer between g·T and NP clouds {d:.4} m");
        assert!(d < 0.01, "{task}: chamfer distance {d} m between g·T and NP clouds");
        // Both garments' front colours have green below 0.6, their backs above.
        let front = |c: &[[f32; 6]]| c.iter().filter(|p| p[4] < 0.6).count() as f64 / c.len() as f64;
        assert!((front(&moved) - front(&ob.cloud)).abs() < 0.1, "{task}: front/back colour shares differ");
    }
}
