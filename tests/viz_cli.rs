//! `bench viz` and `bench demos --viz` end to end: each recording is read back with
//! rerun's own decoder (the version `bench` writes with) and must hold every entity
//! the README lists, with the archetype it is documented as.
#![cfg(feature = "viz")]

use re_chunk::Chunk;
use re_log_encoding::DecoderApp;
use re_sdk::log::LogMsg;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn bench(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("bench runs");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("equibench-viz-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Entity path → the component identifiers logged to it (e.g. `Points3D:positions`),
/// and the timelines the file uses.
fn read_back(path: &Path) -> (BTreeMap<String, BTreeSet<String>>, BTreeSet<String>) {
    let file = std::io::BufReader::new(std::fs::File::open(path).expect("the recording exists"));
    let (mut entities, mut timelines) = (BTreeMap::<String, BTreeSet<String>>::new(), BTreeSet::new());
    for msg in DecoderApp::decode_lazy(file) {
        if let LogMsg::ArrowMsg(_, arrow) = msg.expect("a valid rrd stream") {
            let chunk = Chunk::from_arrow_msg(&arrow).expect("a valid chunk");
            // Entity paths print with a leading slash: `/episode_0/cloud`.
            let path = chunk.entity_path().to_string().trim_start_matches('/').to_owned();
            let components = entities.entry(path).or_default();
            components.extend(chunk.component_descriptors().map(|d| d.component.to_string()));
            timelines.extend(chunk.timelines().keys().map(|t| t.to_string()));
        }
    }
    (entities, timelines)
}

/// Asserts that `entity` was logged with a component of `archetype`.
fn has(entities: &BTreeMap<String, BTreeSet<String>>, entity: &str, archetype: &str) {
    let found = entities.get(entity).is_some_and(|c| c.iter().any(|c| c.starts_with(&format!("{archetype}:"))));
    assert!(found, "{entity} ({archetype}) missing; logged: {:#?}", entities.get(entity));
}

/// The entities of every recorded episode (see `equibench::viz`).
fn has_episode_entities(entities: &BTreeMap<String, BTreeSet<String>>, root: &str) {
    let bodies: Vec<_> = entities.keys().filter(|k| k.starts_with(&format!("{root}/bodies/"))).collect();
    assert!(!bodies.is_empty(), "no bodies: {:#?}", entities.keys());
    for b in &bodies {
        has(entities, b, "Transform3D");
    }
    assert!(bodies.iter().any(|b| entities[*b].iter().any(|c| c.starts_with("Mesh3D:"))), "no body meshes");
    has(entities, &format!("{root}/cloud"), "Points3D");
    has(entities, &format!("{root}/arm_0/pose"), "Transform3D");
    has(entities, &format!("{root}/arm_0/pose"), "TransformAxes3D");
    has(entities, &format!("{root}/arm_0/gripper"), "Scalars");
    has(entities, &format!("{root}/arm_0/executed"), "LineStrips3D");
    has(entities, &format!("{root}/progress"), "Scalars");
    has(entities, &format!("{root}/success"), "Scalars");
    has(entities, &format!("{root}/outcome"), "TextLog");
}

#[test]
fn an_etseed_rollout_on_open_door_np_records_every_entity() {
    let dir = scratch("door");
    let (runs, data, rrd) = (dir.join("runs"), dir.join("data"), dir.join("door.rrd"));
    let (runs, data) = (runs.to_str().unwrap(), data.to_str().unwrap());
    // The initial policy: what it does does not matter, what is recorded does.
    let cell = ["--task", "open_door", "--method", "etseed", "--demos", "1", "--runs", runs];
    let (ok, err) = bench(&[&["train"][..], &cell, &["--steps", "0", "--data", data]].concat());
    assert!(ok, "{err}");
    let viz = [&["viz"][..], &cell, &["--setting", "NP", "--episodes", "1", "--out", rrd.to_str().unwrap()]].concat();
    let (ok, err) = bench(&viz);
    assert!(ok, "{err}");
    assert!(err.contains("episode_0 (seed") && err.contains("open it with `rerun"), "{err}");
    assert!(!dir.join("door.rrd.partial").exists());
    let (entities, timelines) = read_back(&rrd);
    assert!(timelines.contains("step"), "{timelines:?}");
    has_episode_entities(&entities, "episode_0");
    has(&entities, "episode_0/arm_0/expert", "LineStrips3D");
    has(&entities, "episode_0/arm_0/chunk", "LineStrips3D");
    has(&entities, "episode_0/arm_0/denoising", "Points3D");
    has(&entities, "episode_0/arm_0/denoising", "Arrows3D");
    assert!(!entities.contains_key("episode_0/cloth"), "the door has no cloth");
    assert!(!entities.keys().any(|k| k.starts_with("episode_1")), "one episode asked for");

    // The recorded rollout is `bench eval`'s first NP episode of the same cell.
    let out = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args([&["eval"][..], &cell, &["--setting", "NP", "--episodes", "1", "--json"]].concat())
        .output()
        .unwrap();
    let row: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON row");
    let steps = row["steps_mean"].as_f64().unwrap();
    let (_, err) = bench(&viz);
    assert!(err.contains(&format!("after {steps} steps")), "eval took {steps} steps; viz: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demos_and_a_garment_rollout_record_their_entities() {
    let dir = scratch("demos");
    let (data, rrd) = (dir.join("data"), dir.join("demos.rrd"));
    let demos = ["demos", "--task", "open_door", "--setting", "NP", "--count", "2", "--out", data.to_str().unwrap()];
    let (ok, err) = bench(&[&demos[..], &["--viz", rrd.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    let (entities, _) = read_back(&rrd);
    for root in ["episode_0", "episode_1"] {
        has_episode_entities(&entities, root);
        assert!(!entities.contains_key(&format!("{root}/arm_0/expert")), "a demo is the expert's own path");
    }

    // An NPO rollout: the expert's transit to the moved cell, then the door.
    let npo = dir.join("npo.rrd");
    let door = ["viz", "--task", "open_door", "--method", "expert", "--setting", "NPO", "--out"];
    let (ok, err) = bench(&[&door[..], &[npo.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    has_episode_entities(&read_back(&npo).0, "episode_0");

    // The cloth, on the garment with the shortest expert.
    let cloth = dir.join("fling.rrd");
    let fling = ["viz", "--task", "fling_garment", "--method", "expert", "--setting", "T", "--out"];
    let (ok, err) = bench(&[&fling[..], &[cloth.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    let (entities, _) = read_back(&cloth);
    has(&entities, "episode_0/cloth", "Mesh3D");
    has(&entities, "episode_0/arm_1/pose", "Transform3D");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_viz_arguments_get_one_line() {
    let dir = scratch("bad");
    let missing = dir.join("no/such/folder/x.rrd");
    for (args, expected) in [
        (vec!["viz", "--task", "open_dor", "--method", "expert", "--setting", "T", "--spawn"], "open_dor"),
        (vec!["viz", "--task", "open_door", "--method", "dp4", "--setting", "T", "--spawn"], "dp4"),
        (vec!["viz", "--task", "open_door", "--method", "expert", "--setting", "T"], "--out"),
        (
            vec![
                "viz",
                "--task",
                "open_door",
                "--method",
                "expert",
                "--setting",
                "T",
                "--out",
                missing.to_str().unwrap(),
            ],
            "does not exist",
        ),
        (
            vec![
                "viz",
                "--task",
                "open_door",
                "--method",
                "etseed",
                "--setting",
                "T",
                "--runs",
                dir.to_str().unwrap(),
                "--out",
                "x.rrd",
            ],
            "checkpoint",
        ),
    ] {
        let (ok, err) = bench(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(err.lines().next().unwrap_or("").contains(expected) || err.contains(expected), "{args:?}: {err}");
    }
    assert!(!missing.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
