//! `sim::se3` (nalgebra) and `policy::lie` (tch) implement the same maps; in f64
//! they must agree to 1e-9 on the same inputs, edge cases included.

use equibench_tests::{pose_to_tensor, tensor_to_matrix, tensor_to_twist, twist_to_tensor};
use nalgebra::{Matrix6, Vector3, Vector6};
use policy::lie;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::se3::{self, Pose, Twist};
use std::f64::consts::PI;
use tch::Tensor;

const TOL: f64 = 1e-9;

fn twists(seed: u64) -> Vec<Twist> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut angles = vec![0.0, 1e-9, 5e-7, se3::TINY_ANGLE, se3::SMALL_ANGLE * 0.99, se3::SMALL_ANGLE * 1.01];
    angles.extend([PI - 1e-4, PI - 1e-6]);
    angles.extend((0..40).map(|_| rng.gen_range(0.0..PI)));
    angles
        .into_iter()
        .map(|angle| {
            let axis = Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0)).normalize();
            let w = axis * angle;
            let u = Vector3::from_fn(|_, _| rng.gen_range(-1.5..1.5));
            Vector6::new(u.x, u.y, u.z, w.x, w.y, w.z)
        })
        .collect()
}

fn assert_pose_eq(sim: &Pose, t: &Tensor, what: &str) {
    let err = (sim.to_homogeneous() - tensor_to_matrix(t)).abs().max();
    assert!(err < TOL, "{what}: the two toolkits differ by {err:e}");
}

#[test]
fn exp_and_log_agree() {
    for xi in twists(1) {
        let h = se3::exp(&xi);
        assert_pose_eq(&h, &lie::exp(&twist_to_tensor(&xi)), &format!("Exp({xi:?})"));
        let err = (se3::log(&h) - tensor_to_twist(&lie::log(&pose_to_tensor(&h)))).abs().max();
        assert!(err < TOL, "Log of Exp({xi:?}) differs by {err:e}");
    }
}

#[test]
fn compose_inverse_interpolate_and_distance_agree() {
    let (xs, ys) = (twists(2), twists(3));
    for (x, y) in xs.iter().zip(&ys) {
        let (a, b) = (se3::exp(x), se3::exp(y));
        let (ta, tb) = (pose_to_tensor(&a), pose_to_tensor(&b));
        assert_pose_eq(&se3::compose(&a, &b), &lie::compose(&ta, &tb), "compose");
        assert_pose_eq(&se3::inverse(&a), &lie::inverse(&ta), "inverse");
        for s in [0.0, 0.25, 0.5, 1.0] {
            let got = lie::interpolate(&Tensor::from(s), &ta, &tb);
            assert_pose_eq(&se3::interpolate(s, &a, &b), &got, &format!("F({s})"));
        }
        let d = lie::geodesic_distance(&ta, &tb).double_value(&[]);
        assert!((se3::geodesic_distance(&a, &b) - d).abs() < TOL, "geodesic distance");
    }
}

#[test]
fn gaussian_with_the_same_noise_agrees() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mean = se3::exp(&twists(5)[10]);
    let mut cov = Matrix6::from_diagonal(&Vector6::new(0.04, 0.01, 0.09, 0.02, 0.05, 0.03));
    cov[(1, 4)] = 0.005;
    cov[(4, 1)] = 0.005;
    let g = se3::Se3Gaussian::new(mean, &cov).unwrap();
    let l = g.scale_tril;
    let rows: Vec<f64> = (0..6).flat_map(|i| (0..6).map(move |j| l[(i, j)])).collect();
    let l_t = Tensor::from_slice(&rows).reshape([6, 6]);
    for _ in 0..20 {
        let eps = Twist::from_fn(|_, _| rng.gen_range(-3.0..3.0));
        let got = lie::gaussian_with_noise(&pose_to_tensor(&mean), &l_t, &twist_to_tensor(&eps));
        assert_pose_eq(&g.at(&eps), &got, "Exp(Lε)·μ");
    }
}

#[test]
fn rotation_representations_agree() {
    for xi in twists(6) {
        let h = se3::exp(&xi);
        let th = pose_to_tensor(&h);
        let r = th.narrow(0, 0, 3).narrow(1, 0, 3);
        let q: Vec<f64> = Vec::try_from(lie::matrix_to_quaternion(&r)).unwrap();
        let want = se3::to_quaternion(&h.rotation);
        let err = q.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < TOL, "quaternion {q:?} vs {want:?}");
        let r6: Vec<f64> = Vec::try_from(lie::matrix_to_rot6d(&r)).unwrap();
        let err = r6.iter().zip(se3::to_rot6d(&h.rotation)).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < TOL, "6-D rotation");
        let a = Vector3::new(xi[0], xi[1], xi[2]);
        let b = Vector3::new(xi[3] + 0.3, xi[4] - 0.2, xi[5] + 0.1);
        let gs = se3::gram_schmidt(&a, &b).unwrap().into_inner();
        let gt = lie::gram_schmidt(&twist_to_tensor(&xi).narrow(0, 0, 3), &Tensor::from_slice(&[b.x, b.y, b.z]));
        let gt: Vec<f64> = Vec::try_from(gt.flatten(0, -1)).unwrap();
        let err = (gs - nalgebra::Matrix3::from_row_slice(&gt)).abs().max();
        assert!(err < TOL, "Gram–Schmidt");
    }
}
