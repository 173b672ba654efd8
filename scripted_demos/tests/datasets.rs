//! Datasets: the same seed gives bit-identical files, the project reads them back,
//! a rebuild with the same key is skipped, and Python's `zarr` 2.x (as the
//! official DP3 / Diffusion Policy code uses it) reads them with the right shapes.

use scripted_demos::dataset::{DemoConfig, build, read};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use rand_chacha::ChaCha8Rng;
use sim::camera::Hit;
use sim::rapier3d::prelude::ColliderHandle;
use sim::se3::Pose;
use sim::world::{ArmCommand, SimFailure, World};
use std::any::Any;
use std::process::Command;
use tasks::{Episode, Setting, Task, TaskName, TaskSpec};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equibench-datasets-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Every file under `dir`, by relative path, with its bytes.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_owned(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn cfg(task: &str, setting: Setting) -> DemoConfig {
    DemoConfig { task: task.parse().unwrap(), setting, count: 3, seed: 5 }
}

#[test]
fn the_same_seed_gives_bit_identical_datasets_that_read_back() {
    for (task, setting) in [("open_door", Setting::NP), ("rotate_triangle", Setting::T)] {
        let (a, b) = (scratch(&format!("{task}-a")), scratch(&format!("{task}-b")));
        let (pa, reused) = build(&cfg(task, setting), &a).unwrap();
        assert!(!reused);
        let (pb, _) = build(&cfg(task, setting), &b).unwrap();
        let (fa, fb) = (files(&pa), files(&pb));
        assert!(fa.len() >= 10, "{:?}", fa.keys());
        assert_eq!(fa, fb, "{task}: two builds differ");
        // Same key: not rebuilt, not touched.
        let (again, reused) = build(&cfg(task, setting), &a).unwrap();
        assert!(reused && again == pa);

        let d = read(&pa).unwrap();
        assert_eq!((d.task.as_str(), d.setting, d.episode_ends.len()), (task, setting, 3));
        let steps = *d.episode_ends.last().unwrap();
        assert_eq!(d.point_cloud.shape, [steps, tasks::make(task).unwrap().spec().cloud_points, 6]);
        assert_eq!(d.attrs["episode_seeds"].as_array().unwrap().len(), 3);
        let _ = std::fs::remove_dir_all(&a);
        let _ = std::fs::remove_dir_all(&b);
    }
}

#[test]
fn a_truncated_or_foreign_dataset_is_rejected_by_name() {
    let root = scratch("bad");
    let (path, _) = build(&cfg("open_bottle_cap", Setting::T), &root).unwrap();
    std::fs::write(path.join("data/state/0.0"), b"short").unwrap();
    let err = read(&path).unwrap_err().to_string();
    assert!(err.contains("data/state/0.0"), "{err}");
    let err = read(&root).unwrap_err().to_string();
    assert!(err.contains("not a Zarr v2 group"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn python_zarr_reads_the_dp3_layout() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let site = repo.join(".deps/python");
    assert!(site.join("zarr").exists(), "Python zarr is not installed in {}: run scripts/setup", site.display());
    let root = scratch("python");
    let (path, _) = build(&cfg("calligraphy", Setting::T), &root).unwrap();
    let script = r#"
import json, sys, zarr
z = zarr.open(sys.argv[1], mode="r")
out = {name: {"shape": list(z[name].shape), "dtype": str(z[name].dtype)}
       for name in ["data/point_cloud", "data/state", "data/action", "data/expert_ee_pose", "meta/episode_ends"]}
out["episode_ends"] = [int(x) for x in z["meta/episode_ends"][:]]
out["task"] = z.attrs["task"]
out["action_sum"] = float(z["data/action"][:].astype("float64").sum())
print(json.dumps(out))
"#;
    let run = Command::new("python3")
        .env("PYTHONPATH", &site)
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .expect("python3 runs");
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let py: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let d = read(&path).unwrap();
    let steps = *d.episode_ends.last().unwrap();
    assert_eq!(py["task"], "calligraphy");
    assert_eq!(py["data/point_cloud"]["shape"], serde_json::json!([steps, 1024, 6]));
    assert_eq!(py["data/point_cloud"]["dtype"], "float32");
    assert_eq!(py["data/state"]["shape"], serde_json::json!([steps, 10]));
    assert_eq!(py["data/expert_ee_pose"]["dtype"], "float64");
    assert_eq!(py["meta/episode_ends"]["dtype"], "int64");
    assert_eq!(py["episode_ends"], serde_json::json!(d.episode_ends));
    let ours: f64 = match &d.action.data {
        scripted_demos::zarr::Data::F32(v) => v.iter().map(|&x| x as f64).sum(),
        _ => unreachable!(),
    };
    assert!((py["action_sum"].as_f64().unwrap() - ours).abs() < 1e-6 * ours.abs().max(1.0));
    let _ = std::fs::remove_dir_all(&root);
}

/// A task that is a success from its reset on: the door, its criterion met at once.
struct DoneAtReset(Box<dyn Task>);

impl Task for DoneAtReset {
    fn spec(&self) -> &TaskSpec {
        self.0.spec()
    }
    fn reset(&mut self, frame: Pose, scene: &mut ChaCha8Rng) {
        self.0.reset(frame, scene)
    }
    fn world(&self) -> &World {
        self.0.world()
    }
    fn world_mut(&mut self) -> &mut World {
        self.0.world_mut()
    }
    fn step(&mut self, commands: &[ArmCommand]) -> Result<(), SimFailure> {
        self.0.step(commands)
    }
    fn progress(&self) -> f64 {
        1.0
    }
    fn success(&self) -> bool {
        true
    }
    fn observed(&self) -> Vec<ColliderHandle> {
        self.0.observed()
    }
    fn colour(&self, collider: ColliderHandle, hit: &Hit) -> [f64; 3] {
        self.0.colour(collider, hit)
    }
    fn as_any(&self) -> &dyn Any {
        self.0.as_any()
    }
}

#[test]
fn an_episode_already_a_success_at_reset_is_no_demo() {
    let seed = 17;
    let door: TaskName = "open_door".parse().unwrap();
    let episode = Episode::new(Box::new(DoneAtReset(door.make())), Setting::T, seed);
    let err = scripted_demos::dataset::record(episode, &mut *scripted_demos::expert_for(door)).unwrap_err();
    let text = err.to_string();
    assert!(text.contains(&format!("seed {seed}: success at reset, before any step")), "{text}");
    // The same episode as the task sets it is a demo.
    assert!(scripted_demos::dataset::record_episode(door, Setting::T, seed).is_ok());
}
