//! The policy pipeline end to end on a real task: trained on one demonstration of
//! `open_door`, `dp3` replays it from the demo's initial state; and so does
//! `etseed_cloud` (the paper's ET-SEED, reading the object's cloud alone) from the
//! paper's start at the handle (`open_door@object`).

use equibench::demos::load_demos;
use equibench::rollouts::policy_rollouts;
use policy::config::{Method, RunConfig, Size};
use policy::train::Trainer;
use scripted_demos::dataset::{DemoConfig, build};
use sim::se3::trajectory_distance;
use tasks::{Episode, Outcome, Setting, Still, TaskName, demo_seed, rollout};

#[test]
fn dp3_trained_on_one_demo_replays_it() {
    // Measured: 0.021 after 1000 steps at batch 8, 0.030 after 1500 (the replay's
    // sampling noise moves it by about 0.01).
    replays_its_one_demo("open_door", Method::Dp3, OVERFIT_STEPS, 0.05);
}

#[test]
fn etseed_cloud_trained_on_one_demo_replays_it_from_the_handle() {
    // Measured: 0.090 after 1000 steps at batch 8, succeeding in the demo's 16 steps.
    // Mutation it fails on: the anchor's loss left out (the chain then runs in an
    // untrained frame): the replay times out at 0.83.
    replays_its_one_demo("open_door@object", Method::EtseedCloud, ETSEED_OVERFIT_STEPS, 0.15);
}

/// Trains `method` on one T demo of `task` for `steps` steps and checks that its rollout
/// from the demo's initial state succeeds within `tolerance` of the demo's path
/// (geodesic distance per step) and a quarter of the still arm's.
fn replays_its_one_demo(task: &str, method: Method, steps: usize, tolerance: f64) {
    tch::set_num_threads(1);
    let task: TaskName = task.parse().unwrap();
    let root = std::env::temp_dir().join(format!("equibench-overfit-{method}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let cfg = DemoConfig { task, setting: Setting::T, count: 1, seed: 0 };
    let (dir, _) = build(&cfg, &root).unwrap();
    let demos = load_demos(&dir, task).unwrap();
    let mut run = RunConfig::preset(method, Size::Small);
    (run.train.steps, run.train.batch, run.train.lr, run.train.warmup, run.train.ema) =
        (steps, OVERFIT_BATCH, 1e-3, 50, None);
    let mut trainer = Trainer::new(run, demos, 0, tch::Device::Cpu, serde_json::json!({})).unwrap();
    while !trainer.done() {
        trainer.step().unwrap();
    }
    eprintln!("losses: {:?}", trainer.meta.losses.iter().step_by(5).collect::<Vec<_>>());
    let mut policy = trainer.into_policy();
    let seed = demo_seed(0, 0);
    let replay = policy_rollouts(&mut policy, task, Setting::T, &[seed]).remove(0);
    let mut ep = Episode::new(task.make(), Setting::T, seed);
    let demo = rollout(&mut ep, &mut *scripted_demos::expert_for(task), false, |_, _, _| {});
    let distance = trajectory_distance(&replay.ee_trajectory, &demo.ee_trajectory).unwrap();
    let mut ep = Episode::new(task.make(), Setting::T, seed);
    let still = rollout(&mut ep, &mut Still::default(), false, |_, _, _| {});
    let still_distance = trajectory_distance(&still.ee_trajectory, &demo.ee_trajectory).unwrap();
    eprintln!(
        "{method} on {task}: {:?} in {} steps (the demo {}), geodesic distance to the demo {distance:.4} per step \
         (the still arm's {still_distance:.4})",
        replay.outcome, replay.steps, demo.steps
    );
    assert_eq!(replay.outcome, Outcome::Success);
    assert!(distance < tolerance, "{distance}");
    assert!(distance < still_distance / 4.0, "{distance} against the still arm's {still_distance}");
    let _ = std::fs::remove_dir_all(&root);
}

const OVERFIT_STEPS: usize = 1000;
const OVERFIT_BATCH: usize = 8;
const ETSEED_OVERFIT_STEPS: usize = 1000;
