//! Every evaluation episode samples its policy's noise from a stream of its own
//! (`sim::seeds::plan_stream`): its rollout is the same alone or batched with 19
//! others, and whatever ran before it (`bench eval`'s rows are these rollouts with
//! the expert's as reference; `bench_cli.rs` checks its settings). Checked for the two methods whose sampling
//! draws noise at every denoising step (DDIM's start for `dp3`, DDPM for `equibot`).

use equibench::demos::load_demos;
use equibench::eval::episode_seeds;
use equibench::rollouts::policy_rollouts;
use policy::config::{Method, RunConfig, Size};
use policy::train::Trainer;
use scripted_demos::dataset::{DemoConfig, build};
use sim::se3::trajectory_distance;
use tasks::{Rollout, Setting, TaskName};

/// A barely trained policy: its rollouts still depend on its noise, so the
/// comparisons below can tell one noise from another.
fn barely_trained(method: Method, root: &std::path::Path, task: TaskName) -> policy::policy::DiffusionPolicy {
    let (dir, _) = build(&DemoConfig { task, setting: Setting::T, count: 2, seed: 0 }, root).unwrap();
    let mut run = RunConfig::preset(method, Size::Small);
    run.train.steps = 2;
    if let Some(m) = run.model.equibot_mut() {
        // Ten DDPM steps instead of 100: the same noise plumbing, a tenth of the time.
        (m.diffusion.train_steps, m.diffusion.inference_steps) = (10, 10);
    }
    let mut trainer =
        Trainer::new(run, load_demos(&dir, task).unwrap(), 3, tch::Device::Cpu, serde_json::json!({})).unwrap();
    while !trainer.done() {
        trainer.step().unwrap();
    }
    trainer.into_policy()
}

#[test]
fn an_episode_samples_the_same_noise_alone_batched_or_after_the_other_setting() {
    tch::set_num_threads(1);
    let root = std::env::temp_dir().join(format!("equibench-episode-noise-{}", std::process::id()));
    let door: TaskName = "open_door".parse().unwrap();
    let (t_seeds, np_seeds) = (episode_seeds(3, 20), episode_seeds(3, 8));
    for method in [Method::Dp3, Method::Equibot] {
        let mut policy = barely_trained(method, &root, door);
        let mut run = |setting, seeds: &[u64]| policy_rollouts(&mut policy, door, setting, seeds);
        let (t, np_after_t) = (run(Setting::T, &t_seeds), run(Setting::NP, &np_seeds));
        let last_pose = |r: &Rollout| r.ee_trajectory.last().unwrap()[0];
        assert!(t.iter().any(|r| last_pose(r) != last_pose(&t[0])), "{method}: the noise must matter");
        assert_eq!(run(Setting::NP, &np_seeds), np_after_t, "{method}: NP alone against NP after T");
        // Alone, the same noise and outcome; libtorch's kernels depend on the batch size,
        // so the floats agree to about 1e-7 (another noise moves them by 1e-2).
        let (alone, batched) = (&run(Setting::T, &t_seeds[..1])[0], &t[0]);
        let exact = |r: &Rollout| (r.outcome.clone(), r.steps, r.slips.len());
        assert_eq!(exact(alone), exact(batched), "{method}: episode 0 alone against batched with 19");
        assert!((alone.progress - batched.progress).abs() < 1e-5, "{method}");
        let distance = trajectory_distance(&alone.ee_trajectory, &batched.ee_trajectory).unwrap();
        assert!(distance < 1e-5, "{method}: alone and batched trajectories {distance} apart per step");
    }
    let _ = std::fs::remove_dir_all(&root);
}
