//! `bench chain`: ET-SEED's SE(3) chain measured on a cell's own demos,
//! teacher-forced (policy::etseed::ChainDiagnosis): the training loss per k, the
//! cloud anchor's error, and the last step's error from the forward process's H¹ and
//! from the sampler's own, so that a policy that does not learn says where.

use anyhow::{Result, bail};
use policy::data::{Demos, Windows};
use policy::etseed::ChainDiagnosis;
use policy::policy::DiffusionPolicy;

/// The diagnosis of `policy`'s chain on the first `windows` training windows of
/// `demos` (all of them when `None`), 64 at a time, its noise drawn from `seed`.
pub fn diagnose(policy: &DiffusionPolicy, demos: &Demos, seed: u64, windows: Option<usize>) -> Result<ChainDiagnosis> {
    let all = Windows::new(&demos.episode_ends, policy.meta.run.horizons);
    let n = windows.unwrap_or(all.len()).min(all.len());
    let mut rng = sim::seeds::stream(seed, sim::seeds::Purpose::Training);
    let mut parts = Vec::new();
    for chunk in (0..n as i64).collect::<Vec<_>>().chunks(64) {
        let Some(d) = policy.chain_diagnosis(&all.batch(demos, chunk), &mut rng) else {
            bail!("method {} has no SE(3) chain to diagnose (ET-SEED's SE(3) process only)", policy.meta.run.method)
        };
        parts.push(d);
    }
    ChainDiagnosis::merge(&parts).ok_or_else(|| anyhow::anyhow!("the demos hold no training window"))
}

/// The diagnosis as lines for the terminal, lengths in mm and angles in degrees.
pub fn describe(d: &ChainDiagnosis) -> String {
    let e = |p: &policy::etseed::PoseError| format!("{:.1} mm, {:.2}°", 1e3 * p.translation, p.rotation.to_degrees());
    let mut s = format!("{} training windows, teacher-forced\n", d.windows);
    for (lo, hi, loss) in &d.loss_by_k {
        s += &format!("  loss at k {lo}–{hi}: {loss:.4}\n");
    }
    s += &format!("  loss at k 1 (the last step): {:.4}\n", d.last_step_loss);
    s += &format!("  H⁰ from the forward process's H¹: {}\n", e(&d.last_step_from_forward));
    s += &format!("  H⁰ from the sampler's own H¹: {}\n", e(&d.last_step_from_sampler));
    s += &format!("  the sampler's H¹ off the forward process's path: {}\n", e(&d.sampler_h1_off_path));
    if let Some(a) = &d.anchor {
        s += &format!("  the cloud anchor off each arm's first pose: {}\n", e(a));
    }
    s
}
