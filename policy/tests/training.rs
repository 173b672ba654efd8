//! The shared machinery end to end on small synthetic data: shapes, checkpoint
//! round trips, exact resumption, and the errors a user meets.

use policy::checkpoint;
use policy::config::{Method, RunConfig, Size};
use policy::data::{Demos, ObsBatch};
use policy::nets::{ConditionalUnet1d, Dp3Encoder, UnetConfig};
use policy::policy::{DiffusionPolicy, Policy};
use policy::random::Noise;
use policy::train::{TrainError, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn};

const POINTS: usize = 64;
const DIM: usize = 10;

/// Two short episodes of a smooth synthetic trajectory.
fn demos() -> Demos {
    // One intra-op thread: the test harness already runs tests side by side.
    tch::set_num_threads(1);
    let steps = 2 * 20;
    let cloud = (0..steps * POINTS * 6).map(|i| ((i as f32) * 0.37).sin() * 0.2).collect();
    let rows =
        |phase: f32| (0..steps * DIM).map(move |i| ((i / DIM) as f32 * 0.1 + (i % DIM) as f32 + phase).cos()).collect();
    Demos::new(Path::new("synthetic"), cloud, POINTS, rows(0.0), rows(0.05), DIM, vec![20, 40]).unwrap()
}

fn tiny_run(method: Method) -> RunConfig {
    let mut run = RunConfig::preset(method, Size::Small);
    let m = run.model.dp3_mut().expect("a DP3 method");
    m.encoder.point_dims = vec![16, 16];
    m.encoder.cloud_out = 16;
    m.encoder.state_dims = vec![16];
    m.unet = UnetConfig { down_dims: vec![16, 32], kernel: 3, groups: 8, step_embed: 16 };
    run.train.batch = 4;
    run.train.steps = 6;
    run.train.warmup = 2;
    run.train.checkpoint_every = 3;
    run
}

fn tiny_equibot() -> RunConfig {
    let mut run = RunConfig::preset(Method::Equibot, Size::Small);
    let m = run.model.equibot_mut().expect("EquiBot's network");
    (m.encoder.hidden, m.encoder.latent, m.encoder.layers) = (8, 8, 2);
    m.unet.down_dims = vec![8, 16];
    m.diffusion.train_steps = 20;
    m.diffusion.inference_steps = 20;
    run.train.batch = 4;
    run.train.steps = 6;
    run.train.warmup = 2;
    run.train.checkpoint_every = 3;
    run
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equibench-policy-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn obs(b: i64) -> ObsBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    ObsBatch {
        cloud: policy::random::randn(&mut rng, &[b, 2, POINTS as i64, 6]) * 0.2,
        state: policy::random::randn(&mut rng, &[b, 2, DIM as i64]),
    }
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn encoder_and_unet_hold_their_documented_shapes() {
    // This test draws from libtorch's generator: hold its lock, so networks built
    // by the tests beside it initialise as their seeds say.
    policy::random::with_torch_seed(0, encoder_and_unet_shapes);
}

fn encoder_and_unet_shapes() {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = RunConfig::preset(Method::Dp3, Size::Small).model.dp3().unwrap().clone();
    let enc = Dp3Encoder::new(vs.root() / "e", DIM, &cfg.encoder);
    let cloud = Tensor::randn([3, 2, 200, 6], (Kind::Float, Device::Cpu));
    let state = Tensor::randn([3, 2, DIM as i64], (Kind::Float, Device::Cpu));
    let cond = enc.forward(&cloud, &state);
    assert_eq!(cond.size(), [3, 2 * cfg.encoder.frame_dim() as i64]);
    let unet = ConditionalUnet1d::new(vs.root() / "u", DIM, cond.size()[1] as usize, &cfg.unet);
    let x = Tensor::randn([3, 16, DIM as i64], (Kind::Float, Device::Cpu));
    let t = Tensor::from_slice(&[0i64, 50, 99]);
    assert_eq!(unet.forward(&x, &t, &cond).size(), [3, 16, DIM as i64]);
    assert_eq!(ConditionalUnet1d::horizon_multiple(&cfg.unet), 4);
    // The encoder reads only its first `points` points.
    let beyond = cloud.copy();
    let _ = beyond.narrow(2, cfg.encoder.points as i64, 200 - cfg.encoder.points as i64).fill_(5.0);
    assert!(max_diff(&enc.forward(&beyond, &state), &cond) == 0.0);
    // Colour is read when `use_color` is on (the presets), ignored when off.
    let recoloured = cloud.copy();
    let _ = recoloured.narrow(3, 3, 3).fill_(-1.0);
    assert!(max_diff(&enc.forward(&recoloured, &state), &cond) > 0.0);
    let xyz = Dp3Encoder::new(
        vs.root() / "xyz",
        DIM,
        &policy::nets::EncoderConfig { use_color: false, ..cfg.encoder.clone() },
    );
    assert!(max_diff(&xyz.forward(&recoloured, &state), &xyz.forward(&cloud, &state)) == 0.0);
}

#[test]
fn a_checkpoint_round_trip_gives_identical_outputs() {
    let dir = scratch("roundtrip");
    let mut t = Trainer::new(tiny_run(Method::Dp3), demos(), 1, Device::Cpu, serde_json::json!({"task": "x"})).unwrap();
    while !t.done() {
        t.step().unwrap();
    }
    t.save(&dir).unwrap();
    let noise = || Noise::seeded(4, 3);
    let mut live = t.into_policy();
    let mut loaded = DiffusionPolicy::load(&dir, Device::Cpu).unwrap();
    let o = obs(3);
    let (a, b) = (live.predict(&o, &mut noise()), loaded.predict(&o, &mut noise()));
    assert_eq!(a.size(), [3, 16, DIM as i64]);
    assert_eq!(max_diff(&a, &b), 0.0);
    let executed = loaded.act(&o, &mut noise());
    assert_eq!(executed.size(), [3, 8, DIM as i64]);
    // A shorter open loop executes the same chunk's first actions; one past the
    // prediction (obs 2 − 1 + 16 > 16) is refused.
    let mut short = loaded.with_exec(3).unwrap();
    assert_eq!(max_diff(&short.act(&o, &mut noise()), &executed.narrow(1, 0, 3)), 0.0);
    assert!(short.with_exec(16).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_resumed_run_ends_with_the_weights_of_an_uninterrupted_one() {
    let (whole, split) = (scratch("whole"), scratch("split"));
    let mut t = Trainer::new(tiny_run(Method::Dp3Aug), demos(), 2, Device::Cpu, serde_json::json!({})).unwrap();
    while !t.done() {
        t.step().unwrap();
    }
    t.save(&whole).unwrap();
    let mut t = Trainer::new(tiny_run(Method::Dp3Aug), demos(), 2, Device::Cpu, serde_json::json!({})).unwrap();
    for _ in 0..3 {
        t.step().unwrap();
    }
    assert!(t.checkpoint_due());
    t.save(&split).unwrap();
    drop(t);
    let mut t = Trainer::resume(&split, tiny_run(Method::Dp3Aug), demos(), Device::Cpu).unwrap();
    assert_eq!(t.step_count(), 3);
    while !t.done() {
        t.step().unwrap();
    }
    t.save(&split).unwrap();
    for file in ["model.safetensors", "ema.safetensors", "optimizer.safetensors"] {
        let read = |d: &Path| {
            let mut v = Tensor::read_safetensors(checkpoint::current(d).join(file)).unwrap();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v
        };
        let (a, b) = (read(&whole), read(&split));
        assert_eq!(a.len(), b.len());
        for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
            assert_eq!(na, nb);
            assert_eq!(max_diff(ta, tb), 0.0, "{file}: {na}");
        }
    }
    for d in [whole, split] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn mismatched_or_truncated_checkpoints_are_errors_naming_the_file() {
    let dir = scratch("mismatch");
    let mut t = Trainer::new(tiny_run(Method::Dp3), demos(), 3, Device::Cpu, serde_json::json!({})).unwrap();
    t.step().unwrap();
    t.save(&dir).unwrap();
    // Resuming with another configuration names checkpoint.json.
    let mut other = tiny_run(Method::Dp3);
    other.model.dp3_mut().unwrap().unet.down_dims = vec![16, 64];
    let err = Trainer::resume(&dir, other, demos(), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("checkpoint.json") && err.contains("another configuration"), "{err}");
    // Weights of another size: named tensor and file.
    let json = checkpoint::current(&dir).join("checkpoint.json");
    let mut meta = checkpoint::read_meta(&checkpoint::current(&dir)).unwrap();
    meta.run.model.dp3_mut().unwrap().unet.down_dims = vec![16, 64];
    std::fs::write(&json, serde_json::to_string(&meta).unwrap()).unwrap();
    let err = DiffusionPolicy::load(&dir, Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("ema.safetensors") && err.contains("shape"), "{err}");
    // A truncated weights file.
    meta.run.model.dp3_mut().unwrap().unet.down_dims = vec![16, 32];
    std::fs::write(&json, serde_json::to_string(&meta).unwrap()).unwrap();
    let weights = checkpoint::current(&dir).join("ema.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let err = DiffusionPolicy::load(&dir, Device::Cpu).err().unwrap().to_string();
    assert!(err.starts_with(&weights.display().to_string()), "{err}");
    // A checkpoint.json that is not JSON.
    std::fs::write(&json, "{\"format_version\": 1, ").unwrap();
    let err = DiffusionPolicy::load(&dir, Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("checkpoint.json") && err.contains("not valid JSON"), "{err}");
    // No checkpoint at all.
    let err = DiffusionPolicy::load(&dir.join("nothing"), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("no checkpoint here"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_diverging_run_stops_with_a_clear_error() {
    let mut run = tiny_run(Method::Dp3);
    (run.train.lr, run.train.warmup, run.train.grad_clip, run.train.steps) = (1e30, 0, None, 50);
    let mut t = Trainer::new(run, demos(), 4, Device::Cpu, serde_json::json!({})).unwrap();
    let err = (0..50).find_map(|_| t.step().err()).expect("the loss diverges");
    assert!(matches!(err, TrainError::NonFiniteLoss { .. }), "{err}");
    assert!(err.to_string().contains("the loss is"), "{err}");
}

#[test]
fn training_lowers_the_loss() {
    let mut run = tiny_run(Method::Dp3);
    (run.train.steps, run.train.lr, run.train.batch) = (150, 3e-3, 16);
    let mut t = Trainer::new(run, demos(), 5, Device::Cpu, serde_json::json!({})).unwrap();
    while !t.done() {
        t.step().unwrap();
    }
    let l = &t.meta.losses;
    assert!(l.last().unwrap().1 < 0.5 * l[0].1, "{l:?}");
}

#[test]
fn equibot_trains_resumes_and_round_trips_through_its_checkpoint() {
    let (whole, split) = (scratch("equibot-whole"), scratch("equibot-split"));
    let run = tiny_equibot();
    let mut t = Trainer::new(run.clone(), demos(), 7, Device::Cpu, serde_json::json!({})).unwrap();
    let norm = t.meta.fitted.target_norm.expect("EquiBot fits its target norm");
    assert!(norm > 0.0 && norm.is_finite(), "target_norm {norm}");
    while !t.done() {
        t.step().unwrap();
    }
    t.save(&whole).unwrap();
    let noise = || Noise::seeded(4, 2);
    let o = obs(2);
    let a = t.into_policy().predict(&o, &mut noise());
    assert_eq!(a.size(), [2, 16, DIM as i64]);
    let mut loaded = DiffusionPolicy::load(&whole, Device::Cpu).unwrap();
    assert_eq!(max_diff(&a, &loaded.predict(&o, &mut noise())), 0.0);
    // Resumed half-way, the run ends where the uninterrupted one did.
    let mut t = Trainer::new(run.clone(), demos(), 7, Device::Cpu, serde_json::json!({})).unwrap();
    for _ in 0..3 {
        t.step().unwrap();
    }
    t.save(&split).unwrap();
    let mut t = Trainer::resume(&split, run, demos(), Device::Cpu).unwrap();
    while !t.done() {
        t.step().unwrap();
    }
    assert_eq!(max_diff(&t.into_policy().predict(&o, &mut noise()), &a), 0.0);
    // A DP3 configuration does not read EquiBot's weights.
    let err = Trainer::resume(&whole, tiny_run(Method::Dp3), demos(), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("checkpoint.json"), "{err}");
    for d in [whole, split] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn networks_built_side_by_side_initialise_as_their_seed_says() {
    let weights = || {
        let t = Trainer::new(tiny_run(Method::Dp3), demos(), 6, Device::Cpu, serde_json::json!({})).unwrap();
        t.into_policy().predict(&obs(1), &mut Noise::seeded(0, 1))
    };
    let alone = weights();
    let side_by_side: Vec<Tensor> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..4).map(|_| s.spawn(|| (0..5).map(|_| weights()).last().unwrap())).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for out in &side_by_side {
        assert_eq!(max_diff(out, &alone), 0.0);
    }
}

#[test]
fn a_checkpoint_of_an_older_etseed_is_refused_by_name() {
    // ET-SEED's chain moved from world poses (revision 1, files without the field)
    // to poses relative to the end effector: such a checkpoint must not load.
    let dir = scratch("etseed-revision");
    let mut run = RunConfig::preset(Method::Etseed, Size::Small);
    let m = run.model.etseed_mut().expect("ET-SEED's network");
    (m.points, m.knn, m.channels, m.layers, m.radial_hidden, m.diffusion.steps) = (16, 4, 2, 1, 4, 3);
    (run.train.batch, run.train.steps, run.train.warmup) = (2, 1, 0);
    let mut t = Trainer::new(run, demos(), 7, Device::Cpu, serde_json::json!({})).unwrap();
    t.step().unwrap();
    t.save(&dir).unwrap();
    assert!(DiffusionPolicy::load(&dir, Device::Cpu).is_ok());
    let json = checkpoint::current(&dir).join("checkpoint.json");
    let mut meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    meta["run"]["model"]["etseed"].as_object_mut().expect("the model's fields").remove("revision");
    std::fs::write(&json, meta.to_string()).unwrap();
    let err = DiffusionPolicy::load(&dir, Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("checkpoint.json") && err.contains("revision 1"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every method's `medium` network, as `bench run --size medium` trains it, builds on
/// the data and takes a step to a finite loss (at batch 2, to stay quick).
#[test]
fn every_method_trains_a_step_at_medium() {
    for m in Method::every() {
        let mut run = RunConfig::preset(m, Size::Medium);
        run.train.batch = 2;
        let mut t = Trainer::new(run, demos(), 8, Device::Cpu, serde_json::json!({}))
            .unwrap_or_else(|e| panic!("{m} at medium: {e}"));
        let loss = t.step().unwrap_or_else(|e| panic!("{m} at medium: {e}"));
        assert!(loss.is_finite() && loss > 0.0, "{m} at medium: loss {loss}");
    }
}
