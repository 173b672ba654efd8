//! The first phase of every expert in NPO: each arm goes from where it starts to
//! where its task laid it out (`Episode::cell_starts`), along the path that
//! `Episode::new` found around the scene (`Episode::transits`), turning to the
//! laid-out orientation in proportion to the distance covered, gripper open. From
//! there the task's own expert runs as it does in NP.

use super::near;
use sim::se3::Pose;
use sim::world::ArmCommand;
use tasks::Episode;
use tasks::common::pose;
use tasks::transit;

/// One arm's path: waypoints in the task frame, and the next one to reach.
#[derive(Debug, Clone)]
struct Leg {
    waypoints: Vec<Pose>,
    next: usize,
}

#[derive(Debug, Clone)]
pub(crate) struct Transit {
    legs: Vec<Leg>,
}

impl Transit {
    /// Every arm's poses along its path, from its start pose in `episode` (called
    /// before the first step).
    pub(crate) fn plan(episode: &Episode) -> Self {
        let legs = episode
            .world()
            .arms
            .iter()
            .zip(&episode.cell_starts)
            .zip(&episode.transits)
            .map(|((arm, goal), points)| {
                let from = arm.local.translation.vector;
                let total = transit::length(&from, points);
                let mut covered = 0.0;
                let mut last = from;
                let waypoints = points
                    .iter()
                    .map(|p| {
                        covered += (p - last).norm();
                        last = *p;
                        let f = if total > 0.0 { covered / total } else { 1.0 };
                        pose(*p, arm.local.rotation.slerp(&goal.rotation, f))
                    })
                    .collect();
                Leg { waypoints, next: 0 }
            })
            .collect();
        Self { legs }
    }

    /// The commands of this step, or `None` once every arm has arrived.
    pub(crate) fn act(&mut self, episode: &Episode) -> Option<Vec<ArmCommand>> {
        let world = episode.world();
        for (leg, arm) in self.legs.iter_mut().zip(&world.arms) {
            while leg.next < leg.waypoints.len() && near(&arm.local, &leg.waypoints[leg.next], 1e-3, 1f64.to_radians())
            {
                leg.next += 1;
            }
        }
        if self.legs.iter().all(|l| l.next == l.waypoints.len()) {
            return None;
        }
        let target = |l: &Leg| l.waypoints[l.next.min(l.waypoints.len() - 1)];
        Some(self.legs.iter().map(|l| ArmCommand { target: world.to_world(&target(l)), gripper: 0.0 }).collect())
    }
}
