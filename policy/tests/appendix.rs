//! The appendix experiments repeat bit for bit from their seed. This test has a
//! binary of its own: the networks draw their initial weights from libtorch's
//! one global generator, and the library's other unit tests, on parallel harness
//! threads, draw from it without `random::with_torch_seed`'s lock.

use policy::appendix::{AppendixConfig, multi_step, single_step};

#[test]
fn the_experiments_are_deterministic_and_learn() {
    let tiny = AppendixConfig { samples: 8, eval_samples: 4, batch: 4, epochs: 6, steps: 3, ..Default::default() };
    let a = single_step(&tiny);
    assert_eq!(a, single_step(&tiny), "same seed, same curves");
    assert_eq!(a.values.len(), 6);
    // P1's target is one constant: it must fall well below its first epoch.
    assert!(a.values[5][0] < 0.5 * a.values[0][0], "{:?}", a.values);
    let m = multi_step(&AppendixConfig { epochs: 2, ..tiny });
    assert_eq!(m.names, ["inv_eqv", "pure_eqv"]);
    assert!(m.values.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
    assert!(m.to_csv().starts_with("epoch,inv_eqv,pure_eqv\n1,"));
}
