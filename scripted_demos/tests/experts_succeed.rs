//! A quick check of every expert on 5 episodes per setting, and of `still`
//! failing; the 50- and 100-episode figures come from `bench eval --method expert`.
//! Rigid-task experts must succeed every time; a garment expert may miss one of
//! the five local initial states (its grasp can close on a coincident particle of
//! another layer of the pile; T and NP share local states, so they miss together).

use rayon::prelude::*;
use scripted_demos::expert_for;
use tasks::{Episode, Outcome, Setting, Still, TASKS, make, rollout};

#[test]
fn experts_succeed_and_still_fails() {
    TASKS.par_iter().for_each(|task| {
        let mut misses = Vec::new();
        for setting in Setting::ALL {
            for seed in 0..5 {
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut *expert_for(task.parse().unwrap()), false, |_, _, _| {});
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
