//! The expert of `example_reach` (ARCHITECTURE.md's "Adding a task", step 3): straight
//! to the hover point, keeping the gripper's orientation; the arm's speed limits
//! make the straight line a few control steps long.

use super::Expert;
use sim::world::ArmCommand;
use tasks::Episode;
use tasks::example_reach::ExampleReach;

#[derive(Debug, Default)]
pub struct ReachExpert;

impl Expert for ReachExpert {
    type Task = ExampleReach;

    fn act(&mut self, task: &ExampleReach, episode: &Episode) -> Vec<ArmCommand> {
        let world = episode.world();
        let ee = world.arms[0].local;
        let target = tasks::common::pose(task.hover_point(), ee.rotation);
        vec![ArmCommand { target: world.to_world(&target), gripper: 0.0 }]
    }
}
