//! A quick check of every expert on 5 episodes per setting, and of `still`
//! failing; the 50- and 100-episode figures come from `bench eval --method expert`.
//! Rigid-task experts must succeed every time; a garment expert may miss one of
//! the five local initial states (its grasp can close on a coincident particle of
//! another layer of the pile; T and NP share local states, so they miss together).

use rayon::prelude::*;
use scripted_demos::expert_for;
use tasks::{Episode, Outcome, Setting, Start, Still, TASKS, make, rollout};

#[test]
fn experts_succeed_and_still_fails() {
    TASKS.par_iter().for_each(|task| {
        let mut misses = Vec::new();
        for setting in Setting::ALL {
            for seed in 0..5 {
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut *expert_for(task.parse().unwrap()), false, |_, _, _| {});
                match setting {
                    Setting::NPO => {
                        assert!(r.reached_start.is_some_and(|k| k > 0), "{task}: the transit reaches the start")
                    }
                    _ => assert_eq!(r.reached_start, Some(0), "{task} {setting}: it starts there"),
                }
                if r.outcome != Outcome::Success {
                    misses
                        .push((seed, format!("{setting} seed {seed}: {:?} at progress {:.2}", r.outcome, r.progress)));
                }
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut Still::default(), false, |_, _, _| {});
                assert_eq!(r.outcome, Outcome::Timeout, "{task} {setting} seed {seed}: still");
            }
        }
        let allowed = if task.ends_with("_garment") { 1 } else { 0 };
        let mut states: Vec<u64> = misses.iter().map(|m| m.0).collect();
        states.sort_unstable();
        states.dedup();
        assert!(
            states.len() <= allowed,
            "{task}: the expert missed from {} of 5 initial states: {misses:?}",
            states.len()
        );
    });
}

/// From the paper's start at the object, every expert that has one succeeds in T, NP
/// and NPO (NPO: its arm at T's contact pose in the world, the transit to the moved
/// object first), every time; and the start is where the arm is (T, NP) or where the
/// transit leads (NPO). Five initial states each.
#[test]
fn experts_succeed_from_the_object_start() {
    let with_start: Vec<&str> = tasks::registry::OBJECT_STARTS.to_vec();
    assert_eq!(with_start, ["rotate_triangle@object", "open_bottle_cap@object", "open_door@object"]);
    with_start.par_iter().for_each(|task| {
        for setting in Setting::ALL {
            for seed in 0..5 {
                let mut ep = Episode::new(make(task).unwrap(), setting, 2000 + seed);
                assert_eq!(ep.start, Start::Object);
                let approach = Episode::new(make(task.split('@').next().unwrap()).unwrap(), setting, 2000 + seed);
                assert_ne!(ep.cell_starts, approach.cell_starts, "{task} {setting}: the object start is another start");
                if setting != Setting::NPO {
                    assert_eq!(
                        ep.world().arms[0].local,
                        ep.cell_starts[0],
                        "{task} {setting}: the arm starts at the object"
                    );
                } else {
                    let last = ep.transits[0].last().unwrap();
                    assert_eq!(
                        *last, ep.cell_starts[0].translation.vector,
                        "{task}: the transit ends at the object start"
                    );
                }
                let r = rollout(&mut ep, &mut *expert_for(task.parse().unwrap()), false, |_, _, _| {});
                assert_eq!(
                    r.outcome,
                    Outcome::Success,
                    "{task} {setting} seed {seed} from the object start: {:?} at {:.2}",
                    r.outcome,
                    r.progress
                );
            }
        }
    });
    let e = "calligraphy".parse::<tasks::TaskName>().unwrap().at(Start::Object).unwrap_err();
    assert!(e.contains("calligraphy has no object start") && e.contains("open_door"), "{e}");
}
