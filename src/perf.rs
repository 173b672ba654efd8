//! `bench perf`: throughput figures of the simulator, measured on this machine.
//! Numbers, not assertions: PERFORMANCE.md quotes them with the machine they ran on.

use anyhow::Result;
use policy::config::{Method, RunConfig, Size};
use policy::data::{Demos, ObsBatch};
use policy::etseed::EtseedBackbone;
use policy::policy::Policy;
use policy::random::Noise;
use policy::train::Trainer;
use serde_json::json;
use sim::rapier3d::prelude::{ColliderBuilder, PhysicsWorld, RevoluteJointBuilder, RigidBodyBuilder, Vector};
use std::time::Instant;
use tasks::{Episode, Setting, TaskName, eval_seed, rollout};

/// One task's figures.
pub struct TaskPerf {
    pub task: TaskName,
    pub physics_steps_per_s: f64,
    pub control_steps_per_s: f64,
    /// Mean capture + farthest point sampling to 1024 points (ms).
    pub capture_ms: f64,
    /// Of a capture: the raw hits, and farthest point sampling of them to 1024 points by
    /// [`sim::camera::farthest_point_sampling`] and by its plain one-point-at-a-time
    /// definition [`sim::camera::fps_reference`] (ms, the same points).
    pub raw_points: usize,
    pub fps_ms: f64,
    pub fps_reference_ms: f64,
    pub cameras: usize,
    /// Mean expert episode without / with observations (s).
    pub expert_episode_s: f64,
    pub demo_episode_s: f64,
}

/// Times `episodes` expert episodes of `task`, without and with observations.
pub fn task_perf(task: TaskName, episodes: usize) -> TaskPerf {
    let (mut control_steps, mut seconds) = (0usize, 0.0f64);
    let mut substeps = 0;
    for i in 0..episodes {
        let mut ep = Episode::new(task.make(), Setting::T, eval_seed(0, i));
        substeps = ep.world().substeps();
        let mut expert = scripted_demos::expert_for(task);
        let start = Instant::now();
        let r = rollout(&mut ep, &mut *expert, false, |_, _, _| {});
        seconds += start.elapsed().as_secs_f64();
        control_steps += r.steps;
    }
    let mut demo_s = 0.0;
    for i in 0..episodes {
        let mut ep = Episode::new(task.make(), Setting::T, eval_seed(0, i));
        let mut expert = scripted_demos::expert_for(task);
        let start = Instant::now();
        rollout(&mut ep, &mut *expert, true, |_, _, _| {});
        demo_s += start.elapsed().as_secs_f64();
    }
    let mut ep = Episode::new(task.make(), Setting::T, eval_seed(0, 0));
    let captures = 20;
    let start = Instant::now();
    for _ in 0..captures {
        ep.observe_points(1024);
    }
    let capture_ms = start.elapsed().as_secs_f64() * 1e3 / captures as f64;
    let raw = ep.capture_raw();
    let time_fps = |fps: fn(&[sim::camera::ColouredPoint], usize) -> Vec<sim::camera::ColouredPoint>| {
        let start = Instant::now();
        for _ in 0..captures {
            std::hint::black_box(fps(std::hint::black_box(&raw), 1024));
        }
        start.elapsed().as_secs_f64() * 1e3 / captures as f64
    };
    let (fps_ms, fps_reference_ms) =
        (time_fps(sim::camera::farthest_point_sampling), time_fps(sim::camera::fps_reference));
    TaskPerf {
        task,
        physics_steps_per_s: (control_steps * substeps) as f64 / seconds,
        control_steps_per_s: control_steps as f64 / seconds,
        capture_ms,
        raw_points: raw.len(),
        fps_ms,
        fps_reference_ms,
        cameras: ep.spec().cameras.len(),
        expert_episode_s: seconds / episodes as f64,
        demo_episode_s: demo_s / episodes as f64,
    }
}

/// The comparison scene: ground, a 5 × 10 grid of resting 5 cm boxes of 0.1 kg,
/// a 5 kg door on a limited, motor-driven hinge; 240 Hz, sleeping off, one thread.
/// Returns physics steps per second.
pub fn reference_scene(steps: usize) -> f64 {
    let mut w = PhysicsWorld::default();
    w.gravity = Vector::new(0.0, 0.0, -9.81);
    w.integration_parameters.dt = 1.0 / 240.0;
    w.insert(
        RigidBodyBuilder::fixed(),
        ColliderBuilder::cuboid(5.0, 5.0, 0.05).translation(Vector::new(0.0, 0.0, -0.05)),
    );
    let box_mass = 0.1 / (0.05f32 * 0.05 * 0.05);
    for i in 0..5 {
        for j in 0..10 {
            let at = Vector::new(-0.5 + 0.1 * i as f32, -0.5 + 0.1 * j as f32, 0.025);
            w.insert(
                RigidBodyBuilder::dynamic().translation(at).can_sleep(false),
                ColliderBuilder::cuboid(0.025, 0.025, 0.025).density(box_mass),
            );
        }
    }
    let frame = w.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(1.0, 0.0, 0.5)));
    let door_volume = 0.8f32 * 0.02 * 1.0;
    let (door, _) = w.insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(1.4, 0.0, 0.5)).can_sleep(false),
        ColliderBuilder::cuboid(0.4, 0.01, 0.5).density(5.0 / door_volume),
    );
    let hinge = RevoluteJointBuilder::new(Vector::new(0.0, 0.0, 1.0))
        .local_anchor1(Vector::new(0.0, 0.0, 0.0))
        .local_anchor2(Vector::new(-0.4, 0.0, 0.0))
        .limits([-1.5, 1.5])
        .motor_velocity(0.5, 10.0)
        .contacts_enabled(false);
    w.insert_impulse_joint(frame, door, hinge);
    for _ in 0..100 {
        w.step();
    }
    let start = Instant::now();
    for _ in 0..steps {
        w.step();
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

/// Particle-steps per second of the default garment (the long-sleeved shirt, about
/// 1000 particles, default parameters), one thread: 2 s of a shirt lifted by a
/// sleeve and swung, so that springs, tethers, drag and the table all work.
/// Returns (particles, substeps per second, particle-steps per second).
pub fn cloth_perf() -> (usize, f64, f64) {
    use sim::cloth::{Cloth, ClothParams};
    use sim::se3::Pose;
    let garment = tasks::garment::long_sleeved_shirt();
    let mesh = garment.mesh(tasks::garment::DEFAULT_PARTICLES);
    let params = ClothParams::default();
    let cuff = mesh.rest[mesh.nearest(garment.left_cuff)];
    let mut cloth = Cloth::new(mesh, params, |p| nalgebra::Vector3::new(p.x, p.y, params.thickness));
    let start = Pose::translation(cuff.x, cuff.y, params.thickness);
    cloth.grab(0, &start, 0.02);
    let dt = 0.1 / params.substeps as f64;
    let substeps = 20 * params.substeps;
    let clock = Instant::now();
    for k in 0..substeps {
        let t = k as f64 * dt;
        let hand = Pose::translation(cuff.x + 0.2 * (2.0 * t).sin(), cuff.y, params.thickness + 0.3 * t.min(1.0));
        cloth.substep(dt, &[hand]);
    }
    let per_s = substeps as f64 / clock.elapsed().as_secs_f64();
    (cloth.len(), per_s, per_s * cloth.len() as f64)
}

/// Training and inference speed of one method at one size, on synthetic data of
/// `open_door`'s shapes (1024 points, one arm).
pub struct PolicyPerf {
    pub label: String,
    pub parameters: i64,
    pub batch: usize,
    pub train_steps_per_s: f64,
    /// One plan (all denoising steps) for one episode, and for 20 at once (ms).
    pub plan_ms: f64,
    pub plan20_ms: f64,
    /// Graph edges per cloud, for the methods on a point graph.
    pub edges_per_cloud: Option<usize>,
}

pub fn policy_perf(label: &str, mut run: RunConfig, device: tch::Device, timed_steps: usize) -> Result<PolicyPerf> {
    let (episodes, len, points, dim) = (2usize, 40usize, 1024usize, 10usize);
    let steps = episodes * len;
    let mut rng = sim::seeds::stream(0, sim::seeds::Purpose::Training);
    let mut draw = |n: usize| policy::random::randn(&mut rng, &[n as i64]);
    let v = |t: tch::Tensor| Vec::<f32>::try_from(t).expect("f32");
    let demos = Demos::new(
        std::path::Path::new("synthetic"),
        v(draw(steps * points * 6)),
        points,
        v(draw(steps * dim)),
        v(draw(steps * dim)),
        dim,
        (1..=episodes).map(|e| e * len).collect(),
    )?;
    // Two warm-up steps, one where a step takes minutes (ET-SEED's paper network).
    let warm_up_steps = if timed_steps >= 2 { 2 } else { 1 };
    run.train.steps = timed_steps + warm_up_steps;
    let batch = run.train.batch;
    let mut trainer = Trainer::new(run, demos, 0, device, json!({}))?;
    let parameters = trainer.net.parameter_count();
    for _ in 0..warm_up_steps {
        trainer.step()?;
    }
    let start = Instant::now();
    for _ in 0..timed_steps {
        trainer.step()?;
    }
    let train_steps_per_s = timed_steps as f64 / start.elapsed().as_secs_f64();
    let to = trainer.meta.run.horizons.obs() as i64;
    let edges_per_cloud = match &trainer.meta.run.model {
        policy::config::ModelConfig::Etseed(m) if m.backbone == EtseedBackbone::Se3Transformer => {
            Some(m.points * m.knn)
        }
        _ => None,
    };
    // Paper-sized configurations (timed over a couple of steps) time one plan, with
    // no warm-up call: EquiBot's 100 DDPM steps at that size take minutes.
    let (repeats, warm_up) = if timed_steps >= 10 { (10, true) } else { (1, false) };
    let mut policy = trainer.into_policy();
    let obs = |b: i64| ObsBatch {
        cloud: tch::Tensor::randn([b, to, points as i64, 6], (tch::Kind::Float, tch::Device::Cpu)),
        state: tch::Tensor::randn([b, to, dim as i64], (tch::Kind::Float, tch::Device::Cpu)),
    };
    let mut time_plan = |b: i64, repeats: usize| {
        let o = obs(b);
        let noise = || Noise::seeded(0, b as usize);
        if warm_up {
            let _ = policy.act(&o, &mut noise());
        }
        let start = Instant::now();
        for _ in 0..repeats {
            let _ = policy.act(&o, &mut noise());
        }
        start.elapsed().as_secs_f64() * 1e3 / repeats as f64
    };
    let plan_ms = time_plan(1, repeats);
    let plan20_ms = time_plan(20, repeats);
    Ok(PolicyPerf {
        label: label.to_owned(),
        parameters,
        batch,
        train_steps_per_s,
        plan_ms,
        plan20_ms,
        edges_per_cloud,
    })
}

/// The configurations `bench perf` times: `dp3` at the three sizes, DP3's "simple"
/// network (the 128/256/384 UNet at batch 32, the paper's encoder on 1024 points),
/// the size of the PyTorch reference network it is timed against (PERFORMANCE.md), and
/// `equibot` and `etseed` at the three sizes, and ET-SEED's ablations and cloud-only
/// forms at `small`.
fn perf_configs() -> Vec<(&'static str, Size, RunConfig, usize)> {
    let mut simple = RunConfig::preset(Method::Dp3, Size::Paper);
    simple.model.dp3_mut().expect("dp3").unet.down_dims = vec![128, 256, 384];
    simple.train.batch = 32;
    // At its batch of 32 (524 288 edges) one training step of ET-SEED's paper network
    // peaks near 22 GB (PERFORMANCE.md, "Fused kernels"): too close to this machine's 24 GiB
    // for a benchmark; batch 16, one timed step of minutes, is timed instead.
    let mut etseed_paper = RunConfig::preset(Method::Etseed, Size::Paper);
    etseed_paper.train.batch = 16;
    vec![
        ("dp3 small", Size::Small, RunConfig::preset(Method::Dp3, Size::Small), 20),
        ("dp3 medium", Size::Medium, RunConfig::preset(Method::Dp3, Size::Medium), 10),
        ("dp3 simple (UNet 128/256/384, batch 32)", Size::Paper, simple, 5),
        ("dp3 paper", Size::Paper, RunConfig::preset(Method::Dp3, Size::Paper), 2),
        ("dp3_aug small", Size::Small, RunConfig::preset(Method::Dp3Aug, Size::Small), 20),
        ("dp3_canon small", Size::Small, RunConfig::preset(Method::Dp3Canon, Size::Small), 20),
        ("equibot small", Size::Small, RunConfig::preset(Method::Equibot, Size::Small), 10),
        ("equibot medium", Size::Medium, RunConfig::preset(Method::Equibot, Size::Medium), 4),
        ("equibot paper", Size::Paper, RunConfig::preset(Method::Equibot, Size::Paper), 2),
        ("equibot_etseed_inputs small", Size::Small, RunConfig::preset(Method::EquibotEtseedInputs, Size::Small), 10),
        ("etseed small", Size::Small, RunConfig::preset(Method::Etseed, Size::Small), 10),
        ("etseed medium", Size::Medium, RunConfig::preset(Method::Etseed, Size::Medium), 2),
        ("etseed paper (training at batch 16)", Size::Paper, etseed_paper, 1),
        ("etseed_no_se3 small", Size::Small, RunConfig::preset(Method::EtseedNoSe3, Size::Small), 10),
        ("etseed_no_se3_world small", Size::Small, RunConfig::preset(Method::EtseedNoSe3World, Size::Small), 10),
        ("etseed_no_eqvdiff small", Size::Small, RunConfig::preset(Method::EtseedNoEqvdiff, Size::Small), 10),
        ("etseed_cloud small", Size::Small, RunConfig::preset(Method::EtseedCloud, Size::Small), 10),
        ("etseed_world small", Size::Small, RunConfig::preset(Method::EtseedWorld, Size::Small), 10),
        #[cfg(feature = "example")]
        ("example_mlp small", Size::Small, RunConfig::preset(Method::ExampleMlp, Size::Small), 20),
    ]
}

/// Prints [`policy_perf`] of each of [`perf_configs`] of `methods` at `sizes` (all
/// of either when empty).
pub fn run_policy(device: tch::Device, methods: &[Method], sizes: &[Size], as_json: bool) -> Result<()> {
    let wanted = |method: Method, size: Size| {
        (methods.is_empty() || methods.contains(&method)) && (sizes.is_empty() || sizes.contains(&size))
    };
    // First, as ET-SEED's paper configuration takes long on a CPU.
    if wanted(Method::Etseed, Size::Small) {
        conv_stack_perf(device, as_json);
        se3t_perf(device, as_json);
        etseed_plan_reuse(device, as_json);
    }
    for (label, _, run, timed) in perf_configs().into_iter().filter(|(_, size, run, _)| wanted(run.method, *size)) {
        let denoising_steps = run.model.denoising_steps();
        let p = policy_perf(label, run, device, timed)?;
        // µs per edge of one cloud's graph: of a training step (over its batch's
        // graphs) and of a whole plan, all K steps (ET-SEED's transformers run once
        // per plan, so a per-step figure would only divide by K).
        let per_edge = p.edges_per_cloud.map(|e| {
            let e = e as f64;
            (1e6 / p.train_steps_per_s / (e * p.batch as f64), 1e3 * p.plan_ms / e, 1e3 * p.plan20_ms / (20.0 * e))
        });
        if as_json {
            println!(
                "{}",
                json!({"config": p.label, "parameters": p.parameters, "batch": p.batch,
                       "train_steps_per_s": p.train_steps_per_s, "plan_ms": p.plan_ms, "plan20_ms": p.plan20_ms,
                       "train_us_per_edge": per_edge.map(|x| x.0), "plan_us_per_edge": per_edge.map(|x| x.1),
                       "plan20_us_per_edge": per_edge.map(|x| x.2),
                       "threads": tch::get_num_threads(), "device": format!("{device:?}")})
            );
        } else {
            if let Some((train, plan, plan20)) = per_edge {
                println!(
                    "{}: {train:.2} µs per edge per training step; {plan:.1} µs per edge per plan (1 episode), {plan20:.1} (each of 20 at once)",
                    p.label
                );
            }
            println!(
                "{} ({:.2} M parameters): training {:.2} steps/s at batch {}; plan ({denoising_steps} denoising steps) {:.1} ms for 1 episode, {:.1} ms for 20 at once ({} threads)",
                p.label,
                p.parameters as f64 / 1e6,
                p.train_steps_per_s,
                p.batch,
                p.plan_ms,
                p.plan20_ms,
                tch::get_num_threads()
            );
        }
    }
    Ok(())
}

/// One `etseed` small plan (all K steps, random weights, `open_door`'s shapes) with the
/// scene computed once, against the same plan as K independent forward passes
/// (graph, harmonics, bases and radial weights rebuilt every step): ms for 1 and 20 episodes.
fn etseed_plan_reuse(device: tch::Device, as_json: bool) {
    use policy::config::ModelConfig;
    use tch::{Kind, Tensor};
    let run = RunConfig::preset(Method::Etseed, Size::Small);
    let ModelConfig::Etseed(config) = &run.model else { unreachable!("ET-SEED's preset") };
    let vs = tch::nn::VarStore::new(device);
    let model = policy::etseed::Etseed::new(vs.root(), config, run.horizons, 10, None);
    let time = |b: i64, reuse: bool| {
        let obs = ObsBatch {
            cloud: Tensor::randn([b, 1, 1024, 6], (Kind::Float, device)),
            state: Tensor::randn([b, 1, 10], (Kind::Float, device)),
        };
        let start = policy::lie::identity(&[b, 4], (Kind::Float, device));
        let plan = || {
            tch::no_grad(|| {
                if reuse {
                    model.denoise(&obs, start.shallow_clone())
                } else {
                    model.denoise_without_reuse(&obs, start.shallow_clone())
                }
            })
        };
        let _ = plan();
        let clock = Instant::now();
        for _ in 0..3 {
            let _ = plan();
        }
        clock.elapsed().as_secs_f64() * 1e3 / 3.0
    };
    let [one, one_indep, twenty, twenty_indep] = [time(1, true), time(1, false), time(20, true), time(20, false)];
    if as_json {
        println!(
            "{}",
            json!({"config": "etseed small plan reuse", "plan_ms": one, "independent_passes_ms": one_indep,
                   "plan20_ms": twenty, "independent_passes20_ms": twenty_indep})
        );
    } else {
        println!(
            "etseed small: a plan reusing its scene takes {one:.1} ms, as {} independent passes {one_indep:.1} ms ({:.2}×); 20 at once {twenty:.1} ms vs {twenty_indep:.1} ms ({:.2}×)",
            config.diffusion.steps,
            one_indep / one,
            twenty_indep / twenty
        );
    }
}

/// The SE(3) convolution stack alone, layer for layer as the dense PyTorch reference
/// (`peers/run dense`, a timing harness outside the repository) builds its nets (4 layers of convolution → mean over each node's incoming edges →
/// non-linearity, 8 channels per degree, kNN-16 graphs of 256-point clouds, batch 8,
/// a constant scalar in): µs per edge of a training step (graph built, forward,
/// backward; no optimiser) for degrees up to 1 and 2. The convolution here has one
/// radial weight per output channel and path after a channel mixing on the nodes,
/// so its function class sits between the reference's `dw:tfn` and `full:tfn`.
fn conv_stack_perf(device: tch::Device, as_json: bool) {
    use policy::nets::se3t::{Conv, Graph, NormNonlinearity};
    use tch::{Kind, Tensor};
    let (batch, points, knn, channels, layers) = (8i64, 256i64, 16usize, 8usize, 4);
    for lmax in 1..=2usize {
        let vs = tch::nn::VarStore::new(device);
        let hidden = vec![channels; lmax + 1];
        let stack: Vec<(Conv, NormNonlinearity)> = (0..layers)
            .map(|i| {
                let input = if i == 0 { vec![1] } else { hidden.clone() };
                let p = vs.root() / format!("layer{i}");
                (Conv::new(&p / "conv", &input, &hidden, 32), NormNonlinearity::new(&p / "norm", &hidden))
            })
            .collect();
        let xyz = Tensor::rand([batch, points, 3], (Kind::Float, device)) * 0.3;
        let nodes = batch * points;
        let step = || {
            let graph = Graph::knn(&xyz, knn, lmax);
            let degree = graph.sum_at_destinations(&graph.length.ones_like()).clamp_min(1.0).reshape([-1, 1, 1]);
            let mut h = vec![Some(Tensor::ones([nodes, 1, 1], (Kind::Float, device)))];
            for (conv, norm) in &stack {
                let messages = conv.forward(&graph, &h);
                h = norm.forward(
                    &messages.iter().map(|m| Some(graph.sum_at_destinations(m.as_ref()?) / &degree)).collect(),
                );
            }
            h[1].as_ref().expect("type-1 output").sum(Kind::Float).backward();
            for mut v in vs.trainable_variables() {
                v.zero_grad();
            }
        };
        step();
        let repeats = 5;
        let clock = Instant::now();
        for _ in 0..repeats {
            step();
        }
        let us = clock.elapsed().as_secs_f64() * 1e6 / repeats as f64 / (nodes * knn as i64) as f64;
        if as_json {
            println!(
                "{}",
                json!({"config": format!("se3 convolution stack degrees 0-{lmax}"), "train_us_per_edge": us})
            );
        } else {
            println!(
                "SE(3) convolution stack, degrees 0–{lmax} ({layers} layers, {channels} channels, kNN {knn}, {points} points × {batch}; as peers' dense): {us:.2} µs per edge per training step"
            );
        }
    }
}

/// The SE(3)-Transformer alone at the size of the PyTorch + e3nn reference
/// (4 blocks, 8 channels per degree, kNN-16 graphs of 256-point clouds, batch 8):
/// µs per edge of a training step (graph built, forward, backward of the summed
/// type-0 output; no optimiser) for hidden degrees up to 1, 2 and 3.
fn se3t_perf(device: tch::Device, as_json: bool) {
    use policy::nets::se3t::{Graph, Se3Transformer};
    use tch::{Kind, Tensor};
    let (batch, points, knn, channels) = (8i64, 256i64, 16usize, 8usize);
    for lmax in 1..=3usize {
        let vs = tch::nn::VarStore::new(device);
        let net = Se3Transformer::new(vs.root(), &vec![channels, 1], &vec![channels; lmax + 1], 4, &vec![channels], 32);
        let xyz = Tensor::randn([batch, points, 3], (Kind::Float, device));
        let nodes = batch * points;
        let features = vec![
            Some(Tensor::randn([nodes, channels as i64, 1], (Kind::Float, device))),
            Some(Tensor::randn([nodes, 1, 3], (Kind::Float, device))),
        ];
        let step = || {
            let graph = Graph::knn(&xyz, knn, lmax);
            net.forward(&graph, &features)[0].as_ref().expect("type-0 output").sum(Kind::Float).backward();
            for mut v in vs.trainable_variables() {
                v.zero_grad();
            }
        };
        step();
        let repeats = 3;
        let clock = Instant::now();
        for _ in 0..repeats {
            step();
        }
        let edges = (nodes * knn as i64) as f64;
        let us = clock.elapsed().as_secs_f64() * 1e6 / repeats as f64 / edges;
        if as_json {
            println!("{}", json!({"config": format!("se3 transformer degrees 0-{lmax}"), "train_us_per_edge": us}));
        } else {
            println!(
                "SE(3)-Transformer, degrees 0–{lmax} (4 blocks, {channels} channels, kNN {knn}, {points} points × {batch}): {us:.2} µs per edge per training step"
            );
        }
    }
}

pub fn run(tasks: &[TaskName], episodes: usize, as_json: bool) -> Result<()> {
    if !as_json {
        println!(
            "{:<18} {:>12} {:>12} {:>16} {:>12} {:>12} {:>12} {:>22}",
            "task", "physics/s", "control/s", "capture 1024", "expert ep", "demo ep", "raw points", "fps (plain fps)"
        );
    }
    for &task in tasks {
        let p = task_perf(task, episodes);
        if as_json {
            println!(
                "{}",
                json!({
                    "task": p.task.as_str(), "physics_steps_per_s": p.physics_steps_per_s, "control_steps_per_s": p.control_steps_per_s,
                    "capture_ms_1024": p.capture_ms, "cameras": p.cameras, "expert_episode_s": p.expert_episode_s, "demo_episode_s": p.demo_episode_s,
                    "raw_points": p.raw_points, "fps_ms_1024": p.fps_ms, "fps_reference_ms_1024": p.fps_reference_ms,
                })
            );
        } else {
            println!(
                "{:<18} {:>12.0} {:>12.0} {:>10.2} ms ×{} {:>10.3} s {:>10.3} s {:>12} {:>7.2} ({:.2}) ms",
                p.task,
                p.physics_steps_per_s,
                p.control_steps_per_s,
                p.capture_ms,
                p.cameras,
                p.expert_episode_s,
                p.demo_episode_s,
                p.raw_points,
                p.fps_ms,
                p.fps_reference_ms
            );
        }
    }
    let (particles, substeps, particle_steps) = cloth_perf();
    if as_json {
        println!(
            "{}",
            json!({"scene": "default garment cloth", "particles": particles, "substeps_per_s": substeps, "particle_steps_per_s": particle_steps})
        );
    } else {
        println!(
            "cloth (default garment, {particles} particles, 1 thread): {substeps:.0} substeps/s = {:.2} M particle-steps/s",
            particle_steps / 1e6
        );
    }
    let reference = reference_scene(2000);
    if as_json {
        println!(
            "{}",
            json!({"scene": "reference: 50 boxes + motor-driven door, 240 Hz, sleeping off, 1 thread", "physics_steps_per_s": reference})
        );
    } else {
        println!(
            "reference scene (50 resting boxes + 5 kg motor-driven door, 240 Hz, sleeping off, 1 thread): {reference:.0} steps/s"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_has_a_small_configuration_to_time() {
        // `bench perf --method M` must time something for every method it accepts.
        for method in Method::every() {
            let timed = perf_configs().iter().any(|(_, size, run, _)| run.method == method && *size == Size::Small);
            assert!(timed, "{method}: add it to perf_configs");
        }
    }
}
