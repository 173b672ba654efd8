//! Cross-crate integration tests of equibench live in `tests/tests/`; this library
//! holds the conversions they share between the simulator's nalgebra types and
//! the policy's tensors.

use nalgebra::{Matrix4, Vector6};
use sim::se3::Pose;
use tch::{Kind, Tensor};

/// A pose as a `[4, 4]` f64 tensor.
pub fn pose_to_tensor(p: &Pose) -> Tensor {
    let m = p.to_homogeneous();
    let rows: Vec<f64> = (0..4).flat_map(|i| (0..4).map(move |j| m[(i, j)])).collect();
    Tensor::from_slice(&rows).reshape([4, 4])
}

/// A `[4, 4]` tensor as a matrix (unchecked; compare it, don't trust it).
pub fn tensor_to_matrix(t: &Tensor) -> Matrix4<f64> {
    let v: Vec<f64> = Vec::try_from(t.to_kind(Kind::Double).flatten(0, -1)).expect("a [4, 4] tensor");
    Matrix4::from_row_slice(&v)
}

/// A twist as a `[6]` f64 tensor.
pub fn twist_to_tensor(xi: &Vector6<f64>) -> Tensor {
    Tensor::from_slice(xi.as_slice())
}

/// A `[6]` tensor as a twist.
pub fn tensor_to_twist(t: &Tensor) -> Vector6<f64> {
    let v: Vec<f64> = Vec::try_from(t.to_kind(Kind::Double)).expect("a [6] tensor");
    Vector6::from_column_slice(&v)
}
