//! Rigid transforms of training data, and DP3+Aug's random ones. A state or
//! action row is `D = 10·arms` numbers, per arm position (3), the two first
//! rotation columns (3 + 3) and the gripper (1): a transform `(R, t)` maps the
//! position to `R·p + t`, each column to `R·c`, and leaves the gripper alone.

use crate::random::normal;
use crate::schedule::AugmentConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

/// `cloud [B, ..., C ≥ 3]`: xyz → R·xyz + t per batch element; `r [B, 3, 3]`, `t [B, 3]`.
pub fn transform_points(cloud: &Tensor, r: &Tensor, t: &Tensor) -> Tensor {
    let size = cloud.size();
    let (b, c) = (size[0], size[size.len() - 1]);
    let flat = cloud.reshape([b, -1, c]);
    let xyz = flat.narrow(2, 0, 3).bmm(&r.transpose(1, 2)) + t.unsqueeze(1);
    Tensor::cat(&[xyz, flat.narrow(2, 3, c - 3)], 2).reshape(size)
}

/// `poses [B, ..., 10·arms]` (see the module doc) under `r [B, 3, 3]`, `t [B, 3]`.
pub fn transform_poses(poses: &Tensor, r: &Tensor, t: &Tensor) -> Tensor {
    let size = poses.size();
    let b = size[0];
    // [B, M, 10] rows, M = everything between batch and arms.
    let rows = poses.reshape([b, -1, 10]);
    let rt = r.transpose(1, 2);
    let p = rows.narrow(2, 0, 3).bmm(&rt) + t.unsqueeze(1);
    let c1 = rows.narrow(2, 3, 3).bmm(&rt);
    let c2 = rows.narrow(2, 6, 3).bmm(&rt);
    Tensor::cat(&[p, c1, c2, rows.narrow(2, 9, 1)], 2).reshape(size)
}

/// `B` random transforms of DP3+Aug: `R = Rz(γ)·Ry(β)·Rx(α)` with each angle uniform in
/// [0, max_angle], `t ~ N(0, (offset_fraction · workspace_size)²)` per axis. `([B,3,3], [B,3])` f32.
pub fn random_transforms(cfg: &AugmentConfig, workspace_size: f64, b: usize, rng: &mut ChaCha8Rng) -> (Tensor, Tensor) {
    let std = cfg.offset_fraction * workspace_size;
    let mut rs = Vec::with_capacity(9 * b);
    let mut ts = Vec::with_capacity(3 * b);
    for _ in 0..b {
        let [a, be, g] = [0; 3].map(|_| rng.gen_range(0.0..=cfg.max_angle));
        let m = nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), g)
            * nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::y_axis(), be)
            * nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::x_axis(), a);
        for i in 0..3 {
            for j in 0..3 {
                rs.push(m[(i, j)] as f32);
            }
        }
        ts.extend([0; 3].map(|_| (normal(rng) * std) as f32));
    }
    (Tensor::from_slice(&rs).reshape([b as i64, 3, 3]), Tensor::from_slice(&ts).reshape([b as i64, 3]))
}

/// The largest extent of the bounding box of `cloud [..., 6]`'s points (m).
pub fn workspace_size(cloud: &Tensor) -> f64 {
    let xyz = cloud.reshape([-1, 6]).narrow(1, 0, 3).to_kind(Kind::Double);
    (xyz.amax([0], false) - xyz.amin([0], false)).max().double_value(&[])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_transform_moves_poses_as_the_lie_group_does() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let cfg = AugmentConfig { max_angle: 1.5, offset_fraction: 0.1 };
        let (r, t) = random_transforms(&cfg, 1.0, 2, &mut rng);
        // Rotations: orthonormal with determinant 1.
        let eye = Tensor::eye(3, (Kind::Float, tch::Device::Cpu)).expand([2, 3, 3], false);
        assert!((r.bmm(&r.transpose(1, 2)) - &eye).abs().max().double_value(&[]) < 1e-5);
        assert!((Tensor::linalg_det(&r) - 1.0).abs().max().double_value(&[]) < 1e-5);
        // A pose row [B=2, T=1, 2 arms · 10] against 4×4 products.
        let h = crate::lie::exp(&Tensor::randn([2, 2, 6], (Kind::Float, tch::Device::Cpu)));
        let (rot, pos) = crate::lie::to_rt(&h);
        let c6 = crate::lie::matrix_to_rot6d(&rot);
        let grip = Tensor::from_slice(&[0.0f32, 1.0, 1.0, 0.0]).reshape([2, 2, 1]);
        let rows = Tensor::cat(&[pos, c6, grip.shallow_clone()], 2).reshape([2, 1, 20]);
        let moved = transform_poses(&rows, &r, &t).reshape([2, 2, 10]);
        let g = crate::lie::from_rt(&r, &t).unsqueeze(1);
        let (want_r, want_t) = crate::lie::to_rt(&g.matmul(&h));
        let want = Tensor::cat(&[want_t, crate::lie::matrix_to_rot6d(&want_r), grip], 2);
        assert!((moved - want).abs().max().double_value(&[]) < 1e-5);
        // Points: colour untouched.
        let cloud = Tensor::rand([2, 3, 6], (Kind::Float, tch::Device::Cpu));
        let moved = transform_points(&cloud, &r, &t);
        assert!((moved.narrow(2, 3, 3) - cloud.narrow(2, 3, 3)).abs().max().double_value(&[]) == 0.0);
    }
}
