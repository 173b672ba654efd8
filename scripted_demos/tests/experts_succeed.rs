//! Quick check of each expert on a few episodes per setting, and of `still`
//! failing; the full 100-episode figures come from `bench eval --method expert`.

use scripted_demos::expert_for;
use tasks::{make, rollout, Episode, Outcome, Setting, Still, TASKS};

#[test]
fn experts_succeed_and_still_fails() {
    for task in TASKS {
        for setting in Setting::ALL {
            for seed in 0..5 {
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut *expert_for(task).unwrap(), false, |_, _, _| {});
                assert_eq!(r.outcome, Outcome::Success, "{task} {setting} seed {seed}: expert ended with {:?} at progress {:.2}", r.outcome, r.progress);
                let mut ep = Episode::new(make(task).unwrap(), setting, 1000 + seed);
                let r = rollout(&mut ep, &mut Still::default(), false, |_, _, _| {});
                assert_eq!(r.outcome, Outcome::Timeout, "{task} {setting} seed {seed}: still");
            }
        }
    }
}
