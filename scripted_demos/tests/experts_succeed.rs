//! A quick check of every expert on 5 episodes per setting, and of `still`
//! failing; the 50- and 100-episode figures come from `bench eval --method expert`.
//! Rigid-task experts must succeed every time; a garment expert may miss once in
//! ten (its grasp can close on a coincident particle of another layer of the pile).

use scripted_demos::expert_for;
use tasks::{make, rollout, Episode, Outcome, Setting, Still, TASKS};

#[test]
fn experts_succeed_and_still_fails() {
    for task in TASKS {
        let mut misses = Vec::new();
        for setting in Setting::ALL {
            for seed in 0..5 {
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut *expert_for(task).unwrap(), false, |_, _, _| {});
                if r.outcome != Outcome::Success {
                    misses.push(format!("{setting} seed {seed}: {:?} at progress {:.2}", r.outcome, r.progress));
                }
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut Still::default(), false, |_, _, _| {});
                assert_eq!(r.outcome, Outcome::Timeout, "{task} {setting} seed {seed}: still");
            }
        }
        let allowed = if task.ends_with("_garment") { 1 } else { 0 };
        assert!(misses.len() <= allowed, "{task}: the expert missed {} of 10: {misses:?}", misses.len());
    }
}
