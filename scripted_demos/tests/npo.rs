//! The NPO setting: the cell is NP's, the arms start where T starts them in the
//! world, and every expert's transit reaches the laid-out start within
//! `TRANSIT_STEPS` without moving a body on the way.

use scripted_demos::expert_for;
use sim::se3::Pose;
use tasks::transit::{self, TRANSIT_STEPS};
use tasks::{Episode, Setting, TASKS, make};

fn world_starts(ep: &Episode) -> Vec<Pose> {
    ep.world().arms.iter().map(|a| a.pose).collect()
}

fn close(a: &Pose, b: &Pose, metres: f64, radians: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() <= metres && a.rotation.angle_to(&b.rotation) <= radians
}

#[test]
fn npo_keeps_t_arms_in_the_world_and_nps_cell() {
    let mut same_cell = 0;
    for task in TASKS {
        for seed in 0..4 {
            let (t, np, npo) =
                [Setting::T, Setting::NP, Setting::NPO].map(|s| Episode::new(make(task).unwrap(), s, seed)).into();
            for (a, b) in world_starts(&t).iter().zip(&world_starts(&npo)) {
                assert!(close(a, b, 1e-9, 1e-9), "{task} seed {seed}: NPO arm starts at {b:?}, T at {a:?}");
            }
            for (a, b) in npo.cell_starts.iter().zip(&np.cell_starts) {
                // The garments lay their arms out through commands in the world: rounding of 1e-16.
                assert!(close(a, b, 1e-9, 1e-9), "{task} seed {seed}: laid-out starts {a:?} and {b:?}");
            }
            same_cell += usize::from(close(&npo.frame, &np.frame, 0.0, 0.0));
            let obstacles = transit::obstacles(&*npo.task);
            for arm in &npo.world().arms {
                assert!(
                    transit::is_clear(&arm.local.translation.vector, &obstacles),
                    "{task} seed {seed}: start not clear"
                );
            }
            assert_eq!(npo.step_limit(), np.step_limit() + TRANSIT_STEPS);
        }
    }
    // NPO's first draw is NP's cell, kept when it leaves the arms a clear start (about a third are).
    assert!(same_cell >= 3, "{same_cell} of 24 NPO cells are NP's");
}

/// Dynamic bodies' task-frame poses.
fn bodies(ep: &Episode) -> Vec<Pose> {
    let physics = &ep.world().physics;
    physics.bodies.iter().filter(|(_, b)| b.is_dynamic()).map(|(h, _)| ep.world().body_local_pose(h)).collect()
}

#[test]
fn the_experts_transit_arrives_in_time_and_touches_nothing() {
    let rigid = TASKS.iter().filter(|t| !t.ends_with("_garment"));
    for task in rigid {
        for seed in 0..12 {
            let mut ep = Episode::new(make(task).unwrap(), Setting::NPO, 500 + seed);
            let before = bodies(&ep);
            let mut expert = expert_for(task.parse().unwrap());
            let arrived = |ep: &Episode| {
                ep.world().arms.iter().zip(&ep.cell_starts).all(|(a, s)| close(&a.local, s, 1e-3, 1f64.to_radians()))
            };
            while !arrived(&ep) {
                assert!(ep.steps < TRANSIT_STEPS, "{task} seed {seed}: transit not done in {TRANSIT_STEPS} steps");
                let commands = expert.act(&ep, None);
                ep.step(&commands);
                assert!(ep.outcome().is_none(), "{task} seed {seed}: the episode ended in transit");
            }
            for (a, b) in before.iter().zip(&bodies(&ep)) {
                assert!(close(a, b, 1e-3, 0.5f64.to_radians()), "{task} seed {seed}: a body moved in transit");
            }
        }
    }
}
