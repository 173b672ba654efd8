//! The paper's appendix experiment ("our proposed Markov process is easier to
//! learn"), on rotations only as there: a fixed asymmetric cloud under random
//! rotations R, and SE(3)-Transformers whose only difference is the type of their
//! inputs and outputs.
//!
//! Single step (the paper's table of feature types), each net trained on the same
//! clouds with an L2 loss on nine numbers:
//! - P1Net: 3 type-0 inputs per point → 9 type-0 outputs, supervised by the identity
//!   (invariant: the same answer for every rotation of the cloud);
//! - P2Net: 3 type-0 inputs → 3 type-1 outputs, supervised by R (the cloud's pose);
//! - P3Net: 1 type-1 input (the point relative to the centroid) → 3 type-1, supervised by R.
//!
//! Multi step, two processes that are both equivariant end to end, trained with
//! supervision on every transition of every piece in each minibatch (teacher
//! forcing) and scored by the final loss |x̂⁰ − R|² of the whole chain run from x^K:
//! - "Inv.+Eqv." (ET-SEED's): x^{k−1} = P1Net(P, x^k, k) for k ≥ 2 with x as nine
//!   scalars, then x⁰ = P2Net(P, x¹). Invariant steps cannot depend on the cloud's
//!   pose, so this process's states x^k, k ≥ 1, are noised identities Exp(σ_k ε)
//!   (the paper leaves them unstated; no other choice is learnable), one draw ε per
//!   piece along its chain so that each state determines the next.
//! - "Pure Eqv.": x^{k−1} = P3Net(P, x^k, k) with x as three type-1 vectors; its
//!   states are R·Exp(σ_k ε), the same noise draws moved with the cloud.
//!
//! σ_k = σ·√(1 − ᾱ_k) on ET-SEED's squared-cosine schedule.

use crate::lie;
use crate::nets::se3t::{Features, Fibre, Graph, Se3Transformer, from_harmonic_order, to_harmonic_order};
use crate::random::{randn, with_torch_seed};
use crate::se3_diffusion::{Se3Diffusion, Se3DiffusionConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// The experiment's sizes; `Default` runs in about a minute on one core.
#[derive(Debug, Clone)]
pub struct AppendixConfig {
    pub points: usize,
    pub knn: usize,
    /// Hidden channels per degree, and the highest hidden degree.
    pub channels: usize,
    pub degree: usize,
    pub layers: usize,
    pub radial_hidden: usize,
    /// Training clouds (each a random rotation of the one shape), and held-out ones for the chain's final loss.
    pub samples: usize,
    pub eval_samples: usize,
    pub batch: usize,
    pub epochs: usize,
    pub lr: f64,
    /// Denoising steps of the multi-step processes, and the rotation noise scale σ (rad).
    pub steps: usize,
    pub sigma: f64,
    pub seed: u64,
}

impl Default for AppendixConfig {
    fn default() -> Self {
        Self {
            points: 32,
            knn: 8,
            channels: 8,
            degree: 1,
            layers: 2,
            radial_hidden: 16,
            samples: 64,
            eval_samples: 16,
            batch: 8,
            epochs: 20,
            lr: 3e-3,
            steps: 10,
            sigma: 0.5,
            seed: 0,
        }
    }
}

/// Loss curves: a value per epoch per named series.
#[derive(Debug, Clone, PartialEq)]
pub struct Curves {
    pub names: Vec<String>,
    /// `[epoch][series]`: the mean training loss of the epoch (single step) or the
    /// held-out final loss after it (multi step).
    pub values: Vec<Vec<f64>>,
}

impl Curves {
    /// `epoch,<names…>` and a row per epoch.
    pub fn to_csv(&self) -> String {
        let mut s = format!("epoch,{}\n", self.names.join(","));
        for (e, row) in self.values.iter().enumerate() {
            s += &format!("{},{}\n", e + 1, row.iter().map(|v| format!("{v:.6e}")).collect::<Vec<_>>().join(","));
        }
        s
    }
}

/// The clouds `[S, N, 3]` (one anisotropic shape, centred, under uniform random
/// rotations) and their rotations `[S, 3, 3]`.
pub fn clouds(cfg: &AppendixConfig, count: usize, rng: &mut ChaCha8Rng) -> (Tensor, Tensor) {
    let scale = Tensor::from_slice(&[0.10f32, 0.06, 0.03]);
    let shape = randn(&mut ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5A4E), &[cfg.points as i64, 3]) * scale;
    let shape = &shape - shape.mean_dim(0, true, Kind::Float);
    let rotations = random_rotations(count, rng);
    (shape.unsqueeze(0).matmul(&rotations.transpose(1, 2)), rotations)
}

/// `[S, 3, 3]`, uniform on SO(3) (normalised Gaussian quaternions).
pub fn random_rotations(count: usize, rng: &mut ChaCha8Rng) -> Tensor {
    let q = randn(rng, &[count as i64, 4]);
    let q = &q / q.norm_scalaropt_dim(2, [1], true);
    lie::quaternion_to_matrix(&q)
}

/// One of the experiment's networks: an SE(3)-Transformer from `input` to `output`, mean-pooled.
struct PNet {
    net: Se3Transformer,
}

impl PNet {
    fn new(p: nn::Path, cfg: &AppendixConfig, input: &Fibre, output: &Fibre) -> Self {
        let hidden = vec![cfg.channels; cfg.degree + 1];
        Self { net: Se3Transformer::new(p, input, &hidden, cfg.layers, output, cfg.radial_hidden) }
    }

    /// `[B, 9]`: the nine type-0 outputs, or the three type-1 outputs as matrix columns (row-major).
    fn forward(&self, graph: &Graph, f: &Features, b: i64) -> Tensor {
        let out = self.net.forward(graph, f);
        let pool = |x: &Tensor| {
            let s = x.size();
            x.reshape([b, -1, s[1], s[2]]).mean_dim(1, false, None::<Kind>)
        };
        match (&out[0], out.get(1).and_then(|x| x.as_ref())) {
            (Some(scalars), None) => pool(scalars).reshape([b, 9]),
            (_, Some(vectors)) => {
                // [B, 3 columns, 3] → the matrix with those columns, row-major.
                from_harmonic_order(&pool(vectors)).transpose(1, 2).reshape([b, 9])
            }
            _ => unreachable!("every P-net has an output"),
        }
    }
}

fn mse(a: &Tensor, b: &Tensor) -> Tensor {
    (a - b).square().mean(Kind::Float)
}

/// Per-point inputs: scalars `[B, S]` broadcast over the points, vectors `[B, V, 3]` likewise.
fn inputs(n: i64, scalars: Option<&Tensor>, vectors: Option<&Tensor>) -> Features {
    let b = scalars.or(vectors).expect("some input").size()[0];
    let s = scalars.map(|s| s.unsqueeze(1).expand([b, n, -1], false).reshape([b * n, -1, 1]));
    let v = vectors.map(|v| to_harmonic_order(&v.unsqueeze(1).expand([b, n, -1, 3], false).reshape([b * n, -1, 3])));
    vec![s, v]
}

/// A random permutation of `0..n` from `rng`.
fn permutation(n: usize, rng: &mut ChaCha8Rng) -> Vec<i64> {
    use rand::seq::SliceRandom;
    let mut v: Vec<i64> = (0..n as i64).collect();
    v.shuffle(rng);
    v
}

/// The single-step experiment: P1Net, P2Net and P3Net trained on the same clouds
/// and minibatches; the mean training loss of each epoch.
pub fn single_step(cfg: &AppendixConfig) -> Curves {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (xyz, rotations) = clouds(cfg, cfg.samples, &mut rng);
    let vs = nn::VarStore::new(Device::Cpu);
    let nets = with_torch_seed(cfg.seed, || {
        [
            PNet::new(vs.root() / "p1", cfg, &vec![3], &vec![9]),
            PNet::new(vs.root() / "p2", cfg, &vec![3], &vec![0, 3]),
            PNet::new(vs.root() / "p3", cfg, &vec![0, 1], &vec![0, 3]),
        ]
    });
    let mut opt = nn::Adam::default().build(&vs, cfg.lr).expect("Adam over the nets");
    let n = cfg.points as i64;
    let mut values = Vec::new();
    for _ in 0..cfg.epochs {
        let order = permutation(cfg.samples, &mut rng);
        let mut sums = [0.0; 3];
        let batches: Vec<&[i64]> = order.chunks(cfg.batch).collect();
        for idx in &batches {
            let idx = Tensor::from_slice(idx);
            let (x, r) = (xyz.index_select(0, &idx), rotations.index_select(0, &idx));
            let b = x.size()[0];
            let graph = Graph::knn(&x, cfg.knn, cfg.degree);
            let ones = Tensor::ones([b, 3], (Kind::Float, Device::Cpu));
            let target_r = r.reshape([b, 9]);
            let identity = Tensor::eye(3, (Kind::Float, Device::Cpu)).reshape([1, 9]).expand([b, 9], false);
            let centred = (&x - x.mean_dim(1, true, Kind::Float)).reshape([b * n, 1, 3]);
            let type0 = inputs(n, Some(&ones), None);
            let p3_in = vec![None, Some(to_harmonic_order(&centred))];
            let losses = [
                mse(&nets[0].forward(&graph, &type0, b), &identity),
                mse(&nets[1].forward(&graph, &type0, b), &target_r),
                mse(&nets[2].forward(&graph, &p3_in, b), &target_r),
            ];
            // The three nets share no parameters: one summed loss trains each on its own.
            opt.backward_step(&(&losses[0] + &losses[1] + &losses[2]));
            for (s, l) in sums.iter_mut().zip(&losses) {
                *s += l.double_value(&[]);
            }
        }
        values.push(sums.iter().map(|s| s / batches.len() as f64).collect());
    }
    Curves { names: vec!["p1net".into(), "p2net".into(), "p3net".into()], values }
}

/// σ_k for k = 0 ..= K (σ_0 = 0).
fn noise_levels(cfg: &AppendixConfig) -> Vec<f64> {
    let d =
        Se3Diffusion::new(Se3DiffusionConfig { steps: cfg.steps, rotation_scale: cfg.sigma, translation_scale: 0.0 });
    (0..=cfg.steps).map(|k| cfg.sigma * (1.0 - d.alpha_bar(k)).sqrt()).collect()
}

/// The chains of `count` data pieces: per k = 0 ..= K, the canonical states
/// Exp(σ_k ε) `[S, 3, 3]` of one draw ε per piece (the identity at k = 0), so that
/// each state determines the next, as along a deterministic sampler's path.
fn canonical_chain(cfg: &AppendixConfig, count: usize, rng: &mut ChaCha8Rng) -> Vec<Tensor> {
    let eps = randn(rng, &[count as i64, 3]);
    noise_levels(cfg).iter().map(|&s| lie::so3_exp(&(&eps * s))).collect()
}

/// The multi-step experiment: the two processes trained on the same clouds and
/// noise draws, every transition of every piece supervised in each minibatch;
/// after each epoch, the final loss of each whole chain on held-out clouds.
pub fn multi_step(cfg: &AppendixConfig) -> Curves {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x4D53);
    let (xyz, rotations) = clouds(cfg, cfg.samples, &mut rng);
    // [K + 1, S, 3, 3]
    let chain = Tensor::stack(&canonical_chain(cfg, cfg.samples, &mut rng), 0);
    let (eval_xyz, eval_rotations) = clouds(cfg, cfg.eval_samples, &mut rng);
    let eval_start = canonical_chain(cfg, cfg.eval_samples, &mut rng).pop().expect("K ≥ 1");
    let vs = nn::VarStore::new(Device::Cpu);
    let (p1, p2, p3) = with_torch_seed(cfg.seed, || {
        (
            PNet::new(vs.root() / "p1", cfg, &vec![10], &vec![9]),
            PNet::new(vs.root() / "p2", cfg, &vec![9], &vec![0, 3]),
            PNet::new(vs.root() / "p3", cfg, &vec![1, 3], &vec![0, 3]),
        )
    });
    let mut opt = nn::Adam::default().build(&vs, cfg.lr).expect("Adam over the nets");
    let (n, big_k) = (cfg.points as i64, cfg.steps as i64);
    let f32s = (Kind::Float, Device::Cpu);
    // x as the nets read it: nine scalars (P1, P2) or three column vectors (P3); k/K per piece `[B, 1]`.
    let scalars = |x: &Tensor| x.reshape([x.size()[0], 9]);
    let columns = |x: &Tensor| x.transpose(1, 2);
    let p1_step = |g: &Graph, x: &Tensor, k: &Tensor| {
        p1.forward(g, &inputs(n, Some(&Tensor::cat(&[scalars(x), k.shallow_clone()], 1)), None), x.size()[0])
    };
    let p2_step = |g: &Graph, x: &Tensor| p2.forward(g, &inputs(n, Some(&scalars(x)), None), x.size()[0]);
    let p3_step =
        |g: &Graph, x: &Tensor, k: &Tensor| p3.forward(g, &inputs(n, Some(k), Some(&columns(x))), x.size()[0]);
    // Pieces repeated over the steps k = K … 1: `[K·B, …]`, step-major.
    let over_steps = |t: &Tensor| t.repeat_interleave_self_int(1, 0, None).repeat([big_k, 1, 1]);
    let mut values = Vec::new();
    for _ in 0..cfg.epochs {
        for idx in permutation(cfg.samples, &mut rng).chunks(cfg.batch) {
            let idx = Tensor::from_slice(idx);
            let (x, r) = (xyz.index_select(0, &idx), rotations.index_select(0, &idx));
            let b = x.size()[0];
            let states = chain.index_select(1, &idx); // [K + 1, B, 3, 3]
            let from = states.narrow(0, 1, big_k).reshape([big_k * b, 3, 3]); // k = 1 … K
            let to = states.narrow(0, 0, big_k).reshape([big_k * b, 3, 3]); // k − 1
            let k = Tensor::arange_start(1, big_k + 1, f32s).repeat_interleave_self_int(b, 0, None).unsqueeze(1)
                / big_k as f64;
            let graph = Graph::knn(&over_steps(&x), cfg.knn, cfg.degree);
            let rr = over_steps(&r);
            // Inv.+Eqv.: P1 on k ≥ 2 (canonical targets), P2 on k = 1 (target: the pose).
            let g1 = Graph::knn(&x, cfg.knn, cfg.degree);
            let g_rest = Graph::knn(&over_steps(&x).narrow(0, b, (big_k - 1) * b), cfg.knn, cfg.degree);
            let inv = if big_k > 1 {
                let rest = |t: &Tensor| t.narrow(0, b, (big_k - 1) * b);
                mse(&p1_step(&g_rest, &rest(&from), &rest(&k)), &scalars(&rest(&to)))
            } else {
                Tensor::zeros([], f32s)
            };
            let last = mse(&p2_step(&g1, &from.narrow(0, 0, b)), &scalars(&r));
            let inv_loss = (inv * (big_k - 1) as f64 + last) / big_k as f64;
            // Pure Eqv.: the same states moved with the cloud.
            let eqv_loss = mse(&p3_step(&graph, &rr.matmul(&from), &k), &scalars(&rr.matmul(&to)));
            opt.backward_step(&(inv_loss + eqv_loss));
        }
        let final_loss = tch::no_grad(|| {
            let b = cfg.eval_samples as i64;
            let graph = Graph::knn(&eval_xyz, cfg.knn, cfg.degree);
            let (mut inv_x, mut eqv_x) = (eval_start.shallow_clone(), eval_rotations.matmul(&eval_start));
            for k in (1..=big_k).rev() {
                let kk = Tensor::full([b, 1], k as f64 / big_k as f64, f32s);
                inv_x = if k >= 2 { p1_step(&graph, &inv_x, &kk) } else { p2_step(&graph, &inv_x) }.reshape([b, 3, 3]);
                eqv_x = p3_step(&graph, &eqv_x, &kk).reshape([b, 3, 3]);
            }
            let target = eval_rotations.reshape([b, 9]);
            vec![mse(&scalars(&inv_x), &target).double_value(&[]), mse(&scalars(&eqv_x), &target).double_value(&[])]
        });
        values.push(final_loss);
    }
    Curves { names: vec!["inv_eqv".into(), "pure_eqv".into()], values }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> AppendixConfig {
        AppendixConfig { samples: 8, eval_samples: 4, batch: 4, epochs: 2, steps: 3, ..Default::default() }
    }

    #[test]
    fn the_nets_have_their_stated_symmetries() {
        let cfg = tiny();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (x, _) = clouds(&cfg, 2, &mut rng);
        let g = random_rotations(1, &mut rng).squeeze_dim(0);
        let gx = x.matmul(&g.transpose(0, 1));
        let vs = nn::VarStore::new(Device::Cpu);
        let p1 = PNet::new(vs.root() / "p1", &cfg, &vec![3], &vec![9]);
        let p3 = PNet::new(vs.root() / "p3", &cfg, &vec![0, 1], &vec![0, 3]);
        let n = cfg.points as i64;
        let ones = inputs(n, Some(&Tensor::ones([2, 3], (Kind::Float, Device::Cpu))), None);
        let run = |net: &PNet, x: &Tensor, f: &Features| net.forward(&Graph::knn(x, cfg.knn, cfg.degree), f, 2);
        // P1: the same nine numbers for the turned cloud.
        let d = (run(&p1, &gx, &ones) - run(&p1, &x, &ones)).abs().max().double_value(&[]);
        assert!(d < 1e-4, "P1 invariant: {d}");
        // P3: its matrix turns with the cloud (g·M).
        let centred = |x: &Tensor| {
            vec![None, Some(to_harmonic_order(&(x - x.mean_dim(1, true, Kind::Float)).reshape([2 * n, 1, 3])))]
        };
        let m = run(&p3, &x, &centred(&x)).reshape([2, 3, 3]);
        let gm = run(&p3, &gx, &centred(&gx)).reshape([2, 3, 3]);
        let d = (gm - g.matmul(&m)).abs().max().double_value(&[]);
        assert!(d < 1e-4, "P3 equivariant: {d}");
    }
}
