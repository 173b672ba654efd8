//! Equivariance of the world: a scene whose task frame is moved by `g` (gravity
//! included) gets, from the same local initial state, the expert's first plan
//! moved by `g` (to 1e-6) on every task, and on the rigid tasks closed-loop
//! trajectories that agree with the moved originals within 1 mm and 0.5° at every
//! step, with progress within 1%. A flung cloth is chaotic: rounding of the
//! commands' frame change (1e-16) grows into a different drape, so the garments
//! are only approximately equivariant (see `cloth_soundness.rs`).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use scripted_demos::expert_for;
use sim::se3::Pose;
use tasks::frame::{sample_np_transform, sample_t};
use tasks::{Episode, TASKS, make};

fn pose_gap(a: &Pose, b: &Pose) -> (f64, f64) {
    ((a.translation.vector - b.translation.vector).norm(), a.rotation.angle_to(&b.rotation))
}

#[test]
fn moving_the_task_frame_moves_plans_and_trajectories() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    for task in TASKS {
        for trial in 0..3 {
            let seed = 100 + trial;
            let frame = sample_t(&mut rng);
            let g = sample_np_transform(&mut rng);
            let mut a = Episode::in_frame(make(task).unwrap(), frame, seed);
            let mut b = Episode::in_frame(make(task).unwrap(), g * frame, seed);
            let (mut ea, mut eb) = (expert_for(task.parse().unwrap()), expert_for(task.parse().unwrap()));

            let (ca, cb) = (ea.act(&a, None), eb.act(&b, None));
            for (x, y) in ca.iter().zip(&cb) {
                let (dt, dr) = pose_gap(&(g * x.target), &y.target);
                assert!(dt < 1e-6 && dr < 1e-6, "{task} trial {trial}: first plan off by {dt:e} m, {dr:e} rad");
                assert_eq!(x.gripper, y.gripper);
            }
            if task.ends_with("_garment") {
                continue;
            }
            a.step(&ca);
            b.step(&cb);
            let mut step = 1;
            let (mut worst_t, mut worst_r) = (0.0f64, 0.0f64);
            while a.outcome().is_none() || b.outcome().is_none() {
                for (pa, pb) in a.world().arms.iter().zip(&b.world().arms) {
                    let (dt, dr) = pose_gap(&(g * pa.pose), &pb.pose);
                    worst_t = worst_t.max(dt);
                    worst_r = worst_r.max(dr);
                    assert!(
                        dt <= 1e-3 && dr <= 0.5f64.to_radians(),
                        "{task} trial {trial} step {step}: arms {dt:.2e} m, {:.3}° apart",
                        dr.to_degrees()
                    );
                }
                let (qa, qb) = (a.task.progress(), b.task.progress());
                assert!((qa - qb).abs() <= 0.01, "{task} trial {trial} step {step}: progress {qa:.4} vs {qb:.4}");
                let (ca, cb) = (ea.act(&a, None), eb.act(&b, None));
                a.step(&ca);
                b.step(&cb);
                step += 1;
            }
            assert_eq!(a.outcome(), b.outcome(), "{task} trial {trial}");
            println!("{task} trial {trial}: {step} steps, worst gap {worst_t:.1e} m, {:.2e}°", worst_r.to_degrees());
        }
    }
}
