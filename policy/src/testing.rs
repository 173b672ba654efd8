//! What the methods' tests share: random f64 observations and rigid motions of them
//! (the equivariance tests), and the comparison of a fused kernel with its operators.

use crate::data::ObsBatch;
use crate::lie;
use nalgebra::{Rotation3, Unit, Vector3};
use tch::{Device, Kind, Tensor};

/// A rigid motion as (R `[3, 3]`, t `[3]`) f64 tensors, one per `seed`.
pub fn motion(seed: u64) -> (Tensor, Tensor) {
    let axis = Unit::new_normalize(Vector3::new(0.2 + seed as f64, -1.0, 0.5 * seed as f64 - 0.3));
    let m = Rotation3::from_axis_angle(&axis, 0.3 + 0.29 * seed as f64);
    let r = Tensor::from_slice(m.matrix().transpose().as_slice()).reshape([3, 3]); // row-major R
    (r, Tensor::from_slice(&[0.3 * seed as f64, -0.5, 1.0]))
}

/// `b` random f64 observations of two frames: `points` points, `arms` arms' states.
pub fn observation(b: i64, points: i64, arms: i64) -> ObsBatch {
    let xyz = Tensor::randn([b, 2, points, 3], (Kind::Double, Device::Cpu)) * 0.2;
    let rgb = Tensor::rand([b, 2, points, 3], (Kind::Double, Device::Cpu));
    let (poses, grip) = (
        lie::exp(&(Tensor::randn([b, 2, arms, 6], (Kind::Double, Device::Cpu)) * 0.4)),
        Tensor::rand([b, 2, arms, 1], (Kind::Double, Device::Cpu)),
    );
    let (r, t) = lie::to_rt(&poses);
    let state = Tensor::cat(&[t, lie::matrix_to_rot6d(&r), grip], -1).reshape([b, 2, 10 * arms]);
    ObsBatch { cloud: Tensor::cat(&[xyz, rgb], -1), state }
}

/// `obs` with its cloud and state moved by (r, t).
pub fn moved(obs: &ObsBatch, r: &Tensor, t: &Tensor) -> ObsBatch {
    let b = obs.cloud.size()[0];
    let (r, t) = (r.expand([b, 3, 3], false), t.expand([b, 3], false));
    ObsBatch {
        cloud: crate::augment::transform_points(&obs.cloud, &r, &t),
        state: crate::augment::transform_poses(&obs.state, &r, &t),
    }
}

/// Rows `[B, ..., 10·arms]` moved by (r, t).
pub fn moved_rows(rows: &Tensor, r: &Tensor, t: &Tensor) -> Tensor {
    let b = rows.size()[0];
    crate::augment::transform_poses(rows, &r.expand([b, 3, 3], false), &t.expand([b, 3], false))
}

/// `vs`'s variables in their names' order (the store's own order is a hash map's), the
/// normalisations' gains and offsets drawn away from their initial 1 and 0 so that a
/// kernel test sees them matter.
pub fn variables_with_drawn_norms(vs: &tch::nn::VarStore, kind: Kind) -> Vec<(String, Tensor)> {
    let mut variables: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    variables.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, p) in &mut variables {
        if name.contains("norm") {
            tch::no_grad(|| p.copy_(&(Tensor::randn(p.size(), (kind, Device::Cpu)) * 0.5 + 0.5)));
        }
    }
    variables
}

/// A fused kernel's outputs (its value, then the gradients it gives) against the same
/// computed by libtorch's operators, `f64` and `f32` as [`crate::nets`]' kernel tests
/// draw them (`ways(kind)` → `[fused, operators]`): in f64 equal to 1e-10, none of them
/// all zeros (a gradient nothing reaches tests nothing); in f32, where both round, to
/// 1e-4 of each output's largest magnitude. `names` says what output `i` is.
pub fn assert_fused_equals_operators(ways: impl Fn(Kind) -> [Vec<Tensor>; 2], names: &str) {
    let [fused, operators] = ways(Kind::Double);
    assert_eq!(fused.len(), operators.len());
    for (i, (a, b)) in fused.iter().zip(&operators).enumerate() {
        let diff = (a - b).abs().max().double_value(&[]);
        assert!(diff < 1e-10, "f64, output {i} ({names}): {diff}");
        assert!(b.abs().max().double_value(&[]) > 0.0, "output {i} ({names}) is all zeros: nothing tested");
    }
    let [fused, operators] = ways(Kind::Float);
    for (i, (a, b)) in fused.iter().zip(&operators).enumerate() {
        let diff = ((a - b).abs().max() / b.abs().max().clamp_min(1e-6)).double_value(&[]);
        assert!(diff < 1e-4, "f32, output {i} ({names}): relative {diff}");
    }
}
