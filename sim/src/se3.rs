//! The SE(3) Lie toolkit of the simulator, on nalgebra in f64.
//!
//! Conventions shared with `policy::lie` (the two are tested against each other):
//! - A pose is an [`Isometry3<f64>`]; as a matrix, `[[R, t], [0, 1]]` acting on
//!   column vectors, so `compose(a, b) = a · b` applies `b` first.
//! - A twist ξ ∈ se(3) is a 6-vector `(u, ω)`: the translational part `u` first,
//!   then the rotation vector `ω` (axis · angle), the order of the paper's
//!   appendix A. `u` is the Lie-algebra coordinate, not the translation: `t = V(ω)·u`.
//! - A quaternion is `[w, x, y, z]`, returned with `w ≥ 0`.
//! - The 6-D rotation representation is the first two columns of `R`,
//!   `[R00, R10, R20, R01, R11, R21]` (Zhou et al. 2019), mapped back by Gram–Schmidt.
//!
//! The closed forms switch to Taylor series near zero rotation where they would
//! cancel catastrophically; `Log` goes through the quaternion, which stays
//! well-conditioned up to and at an angle of π.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Matrix6, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rand::Rng;
use rand_distr::StandardNormal;

/// A rigid transform in the world or task frame.
pub type Pose = Isometry3<f64>;
/// An element of se(3), ordered `(u, ω)`.
pub type Twist = Vector6<f64>;

/// Why an input is not a valid SE(3) quantity.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Se3Error {
    #[error("matrix is not a rotation: |RᵀR − I| = {orthogonality:.3e}, det = {det:.6} (tolerance {tolerance:.1e})")]
    NotRotation { orthogonality: f64, det: f64, tolerance: f64 },
    #[error("homogeneous matrix has bottom row {row:?}, expected [0, 0, 0, 1]")]
    BadBottomRow { row: [f64; 4] },
    #[error("Gram–Schmidt needs two non-zero, non-parallel vectors; got {a:?} and {b:?}")]
    Degenerate { a: [f64; 3], b: [f64; 3] },
    #[error("quaternion {q:?} has zero or non-finite norm")]
    ZeroQuaternion { q: [f64; 4] },
    #[error("covariance is not symmetric positive definite")]
    NotPositiveDefinite,
}

/// Below this angle `sin θ / θ` and `(1 − cos θ)/θ²` use their series (they are 0/0 at zero).
pub const TINY_ANGLE: f64 = 1e-4;
/// Below this angle the coefficients that cancel, `(θ − sin θ)/θ³` and
/// `(1 − (θ/2)·cot(θ/2))/θ²`, use their series (truncation error < 1e-15 here).
pub const SMALL_ANGLE: f64 = 0.1;
/// Tolerance of [`from_matrix`] on orthogonality and determinant.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// The coefficients `A = sin θ/θ`, `B = (1 − cos θ)/θ²`, `C = (θ − sin θ)/θ³` of
/// the SO(3) and SE(3) exponentials, for `θ² = |ω|²`.
pub fn exp_coefficients(theta2: f64) -> (f64, f64, f64) {
    let t2 = theta2;
    let (a, b) = if t2 < TINY_ANGLE * TINY_ANGLE {
        (1.0 - t2 / 6.0 + t2 * t2 / 120.0, 0.5 - t2 / 24.0 + t2 * t2 / 720.0)
    } else {
        let t = t2.sqrt();
        let s = (0.5 * t).sin();
        (t.sin() / t, 2.0 * s * s / t2)
    };
    let c = if t2 < SMALL_ANGLE * SMALL_ANGLE {
        1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362_880.0 + t2 * t2 * t2 * t2 / 39_916_800.0
    } else {
        let t = t2.sqrt();
        (t - t.sin()) / (t2 * t)
    };
    (a, b, c)
}

/// The coefficient `D = (1 − (θ/2)·cot(θ/2))/θ²` of `V⁻¹ = I − ½[ω]× + D·[ω]×²`.
pub fn log_coefficient(theta2: f64) -> f64 {
    let t2 = theta2;
    if t2 < SMALL_ANGLE * SMALL_ANGLE {
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30_240.0 + t2 * t2 * t2 / 1_209_600.0 + t2 * t2 * t2 * t2 / 47_900_160.0
    } else {
        let half = 0.5 * t2.sqrt();
        (1.0 - half * half.cos() / half.sin()) / t2
    }
}

/// `2·atan2(n, w)/n` for `n = |v|` of a quaternion with `w ≥ 0`: the factor that
/// turns its vector part into the rotation vector.
pub fn quaternion_log_factor(n: f64, w: f64) -> f64 {
    if n < TINY_ANGLE {
        let r2 = n * n / (w * w);
        2.0 / w * (1.0 - r2 / 3.0 + r2 * r2 / 5.0)
    } else {
        2.0 * n.atan2(w) / n
    }
}

/// The skew-symmetric matrix `[ω]×` with `[ω]× v = ω × v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    w.cross_matrix()
}

/// Exp: so(3) → SO(3), the rotation by `|ω|` about `ω/|ω|`.
pub fn so3_exp(omega: &Vector3<f64>) -> UnitQuaternion<f64> {
    let t2 = omega.norm_squared();
    // q = (cos(θ/2), sin(θ/2)/θ · ω); sin(θ/2)/θ = ½·A(θ/2)
    let (half_sinc, cos_half) = if t2 < TINY_ANGLE * TINY_ANGLE {
        (0.5 - t2 / 48.0 + t2 * t2 / 3840.0, 1.0 - t2 / 8.0 + t2 * t2 / 384.0)
    } else {
        let t = t2.sqrt();
        ((0.5 * t).sin() / t, (0.5 * t).cos())
    };
    let v = omega * half_sinc;
    UnitQuaternion::new_unchecked(Quaternion::new(cos_half, v.x, v.y, v.z))
}

/// Log: SO(3) → so(3), the rotation vector with angle in [0, π].
pub fn so3_log(rotation: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = rotation.quaternion();
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let n = v.norm();
    v * quaternion_log_factor(n, w)
}

/// Exp: se(3) → SE(3) for `ξ = (u, ω)`.
pub fn exp(xi: &Twist) -> Pose {
    let u = xi.fixed_rows::<3>(0).into_owned();
    let w = xi.fixed_rows::<3>(3).into_owned();
    let (_, b, c) = exp_coefficients(w.norm_squared());
    let wu = w.cross(&u);
    let t = u + wu * b + w.cross(&wu) * c;
    Isometry3::from_parts(Translation3::from(t), so3_exp(&w))
}

/// Log: SE(3) → se(3), returning `(u, ω)` with `|ω| ≤ π`.
pub fn log(pose: &Pose) -> Twist {
    let w = so3_log(&pose.rotation);
    let t = pose.translation.vector;
    let d = log_coefficient(w.norm_squared());
    let wt = w.cross(&t);
    let u = t - wt * 0.5 + w.cross(&wt) * d;
    Vector6::new(u.x, u.y, u.z, w.x, w.y, w.z)
}

/// `a · b`: `b` expressed in `a`'s frame (apply `b`, then `a`).
pub fn compose(a: &Pose, b: &Pose) -> Pose {
    a * b
}

/// `h⁻¹ = [[Rᵀ, −Rᵀt], [0, 1]]`.
pub fn inverse(h: &Pose) -> Pose {
    h.inverse()
}

/// The paper's interpolation (appendix A): `F(s; a, b) = Exp(s · Log(b · a⁻¹)) · a`,
/// so `F(0) = a` and `F(1) = b`; `s` outside [0, 1] extrapolates along the same curve.
pub fn interpolate(s: f64, a: &Pose, b: &Pose) -> Pose {
    exp(&(log(&(b * a.inverse())) * s)) * a
}

/// The paper's geodesic distance, `sqrt(|Log(RᵀR̂)|² + |t̂ − t|²)`, in radians and
/// metres; symmetric and invariant under `g·a, g·b` for any pose `g`.
pub fn geodesic_distance(a: &Pose, b: &Pose) -> f64 {
    let angle = so3_log(&(a.rotation.inverse() * b.rotation)).norm();
    let dt = b.translation.vector - a.translation.vector;
    (angle * angle + dt.norm_squared()).sqrt()
}

/// The geodesic distance between two trajectories of several arms, `[steps][arms]`:
/// time-aligned, the shorter padded with its last poses, averaged over steps and
/// arms (the paper's Table 2 metric). `None` when either is empty or their arm
/// counts differ.
pub fn trajectory_distance(a: &[Vec<Pose>], b: &[Vec<Pose>]) -> Option<f64> {
    let (la, lb) = (a.last()?, b.last()?);
    if a.iter().chain(b).any(|s| s.len() != la.len()) || la.len() != lb.len() || la.is_empty() {
        return None;
    }
    let steps = a.len().max(b.len());
    let total: f64 = (0..steps)
        .map(|i| {
            let (sa, sb) = (a.get(i).unwrap_or(la), b.get(i).unwrap_or(lb));
            sa.iter().zip(sb).map(|(p, q)| geodesic_distance(p, q)).sum::<f64>()
        })
        .sum();
    Some(total / (steps * la.len()) as f64)
}

/// A Gaussian on SE(3) in the paper's sense (appendix A): `x = Exp(δ)·μ`,
/// `δ ~ N(0, Σ)` in the `(u, ω)` coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Se3Gaussian {
    pub mean: Pose,
    /// Lower Cholesky factor `L` of `Σ = L·Lᵀ`.
    pub scale_tril: Matrix6<f64>,
}

impl Se3Gaussian {
    /// Fails when `covariance` is not symmetric positive definite.
    pub fn new(mean: Pose, covariance: &Matrix6<f64>) -> Result<Self, Se3Error> {
        if (covariance - covariance.transpose()).abs().max() > 1e-12 * covariance.abs().max() {
            return Err(Se3Error::NotPositiveDefinite);
        }
        let chol = covariance.cholesky().ok_or(Se3Error::NotPositiveDefinite)?;
        Ok(Self { mean, scale_tril: chol.l() })
    }

    /// Independent coordinates with standard deviations `sigma = (σu, σω)` (each ≥ 0).
    pub fn isotropic(mean: Pose, sigma_translation: f64, sigma_rotation: f64) -> Self {
        let s =
            [sigma_translation, sigma_translation, sigma_translation, sigma_rotation, sigma_rotation, sigma_rotation];
        Self { mean, scale_tril: Matrix6::from_diagonal(&Vector6::from_column_slice(&s)) }
    }

    /// `Exp(L·ε)·μ` for a given standard-normal `ε`.
    pub fn at(&self, eps: &Twist) -> Pose {
        exp(&(self.scale_tril * eps)) * self.mean
    }

    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Pose {
        let eps = Twist::from_fn(|_, _| rng.sample(StandardNormal));
        self.at(&eps)
    }
}

/// The rotation whose first column is `a/|a|` and whose second is the part of `b`
/// orthogonal to it, normalised; the third is their cross product.
pub fn gram_schmidt(a: &Vector3<f64>, b: &Vector3<f64>) -> Result<Rotation3<f64>, Se3Error> {
    let degenerate = || Se3Error::Degenerate { a: [a.x, a.y, a.z], b: [b.x, b.y, b.z] };
    let na = a.norm();
    if !(na > 0.0 && na.is_finite()) {
        return Err(degenerate());
    }
    let c0 = a / na;
    let b_perp = b - c0 * c0.dot(b);
    let nb = b_perp.norm();
    // Relative to |b|: what is left of a parallel b is rounding noise.
    if !(nb > 1e-9 * b.norm() && nb.is_finite()) {
        return Err(degenerate());
    }
    let c1 = b_perp / nb;
    let c2 = c0.cross(&c1);
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[c0, c1, c2])))
}

/// The homogeneous 4×4 matrix of a pose.
pub fn to_matrix(pose: &Pose) -> Matrix4<f64> {
    pose.to_homogeneous()
}

/// A pose from a homogeneous matrix, checked: rotation block orthonormal with
/// determinant +1 (to [`ROTATION_TOLERANCE`]) and bottom row `[0, 0, 0, 1]`.
pub fn from_matrix(m: &Matrix4<f64>) -> Result<Pose, Se3Error> {
    let row = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if row != [0.0, 0.0, 0.0, 1.0] {
        return Err(Se3Error::BadBottomRow { row });
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    from_rt(&r, &t)
}

/// A pose from a rotation matrix and a translation, the rotation checked as in [`from_matrix`].
pub fn from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Result<Pose, Se3Error> {
    let orthogonality = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if !(orthogonality <= ROTATION_TOLERANCE && (det - 1.0).abs() <= ROTATION_TOLERANCE) {
        return Err(Se3Error::NotRotation { orthogonality, det, tolerance: ROTATION_TOLERANCE });
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Ok(Isometry3::from_parts(Translation3::from(*t), q))
}

/// `(R, t)` of a pose.
pub fn to_rt(pose: &Pose) -> (Matrix3<f64>, Vector3<f64>) {
    (pose.rotation.to_rotation_matrix().into_inner(), pose.translation.vector)
}

/// `[w, x, y, z]` with `w ≥ 0`.
pub fn to_quaternion(rotation: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// The rotation of a quaternion `[w, x, y, z]` of any non-zero length (normalised here).
pub fn from_quaternion(q: [f64; 4]) -> Result<UnitQuaternion<f64>, Se3Error> {
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    let n = quat.norm();
    if !(n.is_finite() && n > 1e-12) {
        return Err(Se3Error::ZeroQuaternion { q });
    }
    Ok(UnitQuaternion::new_unchecked(quat / n))
}

/// The 6-D representation `[R00, R10, R20, R01, R11, R21]`.
pub fn to_rot6d(rotation: &UnitQuaternion<f64>) -> [f64; 6] {
    let r = rotation.to_rotation_matrix().into_inner();
    [r[(0, 0)], r[(1, 0)], r[(2, 0)], r[(0, 1)], r[(1, 1)], r[(2, 1)]]
}

/// The rotation of a 6-D representation, by Gram–Schmidt on its two columns.
pub fn from_rot6d(r6: [f64; 6]) -> Result<UnitQuaternion<f64>, Se3Error> {
    let r = gram_schmidt(&Vector3::new(r6[0], r6[1], r6[2]), &Vector3::new(r6[3], r6[4], r6[5]))?;
    Ok(UnitQuaternion::from_rotation_matrix(&r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

    const TOL: f64 = 1e-12;

    fn random_axis(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        loop {
            let v = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
            if v.norm() > 1e-3 {
                return v.normalize();
            }
        }
    }

    /// Twists whose rotation angles cover the generic range and the edge cases:
    /// exactly zero, below 1e-6, around the series thresholds, and within 1e-4 of π.
    fn test_twists(seed: u64) -> Vec<Twist> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut angles = vec![0.0, 1e-12, 3e-7, 9e-7, TINY_ANGLE * 0.99, TINY_ANGLE * 1.01];
        angles.extend([SMALL_ANGLE * 0.999, SMALL_ANGLE * 1.001, 0.5, 1.0, 2.0, 3.0]);
        angles.extend([PI - 1e-4, PI - 3e-5, PI - 1e-6]);
        for _ in 0..40 {
            angles.push(rng.gen_range(0.0..PI));
        }
        angles
            .into_iter()
            .map(|angle| {
                let w = random_axis(&mut rng) * angle;
                let u = Vector3::from_fn(|_, _| rng.gen_range(-2.0..2.0));
                Vector6::new(u.x, u.y, u.z, w.x, w.y, w.z)
            })
            .collect()
    }

    fn random_pose(rng: &mut ChaCha8Rng) -> Pose {
        let w = random_axis(rng) * rng.gen_range(0.0..PI);
        let t = Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        Isometry3::from_parts(Translation3::from(t), so3_exp(&w))
    }

    fn pose_close(a: &Pose, b: &Pose, tol: f64) -> bool {
        (to_matrix(a) - to_matrix(b)).abs().max() <= tol
    }

    /// Reference Exp from the matrix exponential of the 4×4 generator.
    fn exp_reference(xi: &Twist) -> Matrix4<f64> {
        let mut g = Matrix4::zeros();
        g.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat(&xi.fixed_rows::<3>(3).into_owned()));
        g.fixed_view_mut::<3, 1>(0, 3).copy_from(&xi.fixed_rows::<3>(0));
        g.exp()
    }

    #[test]
    fn exp_matches_matrix_exponential() {
        for xi in test_twists(1) {
            let got = to_matrix(&exp(&xi));
            let want = exp_reference(&xi);
            assert!((got - want).abs().max() < 1e-9, "ξ = {xi:?}: {got} vs {want}");
        }
    }

    #[test]
    fn log_inverts_exp_below_pi() {
        for xi in test_twists(2) {
            let back = log(&exp(&xi));
            assert!((back - xi).abs().max() < TOL, "ξ = {xi:?} came back as {back:?}");
        }
    }

    #[test]
    fn exp_inverts_log() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut poses: Vec<Pose> = (0..50).map(|_| random_pose(&mut rng)).collect();
        poses.extend(test_twists(4).iter().map(exp));
        // Exactly π about an axis: Log picks one of ±ω, both of which map back.
        poses.push(exp(&Vector6::new(0.3, -0.2, 0.1, 0.0, PI, 0.0)));
        poses.push(exp(&Vector6::new(0.3, -0.2, 0.1, PI / 3f64.sqrt(), PI / 3f64.sqrt(), -PI / 3f64.sqrt())));
        for h in poses {
            let back = exp(&log(&h));
            assert!(pose_close(&back, &h, TOL), "{h} came back as {back}");
            assert!(log(&h).fixed_rows::<3>(3).norm() <= PI + 1e-12);
        }
    }

    #[test]
    fn series_match_the_closed_forms_just_below_their_thresholds() {
        // A, B and the quaternion factor switch at TINY_ANGLE; C and D at SMALL_ANGLE.
        let t = TINY_ANGLE * (1.0 - 1e-12);
        let (a, b, _) = exp_coefficients(t * t);
        assert!((a - t.sin() / t).abs() < 1e-15);
        assert!((b - 2.0 * (0.5 * t).sin().powi(2) / (t * t)).abs() < 1e-15);
        let w = (1.0 - t * t).sqrt();
        assert!((quaternion_log_factor(t, w) - 2.0 * t.atan2(w) / t).abs() < 1e-15);
        let t = SMALL_ANGLE * (1.0 - 1e-12);
        let (_, _, c) = exp_coefficients(t * t);
        assert!((c - (t - t.sin()) / (t * t * t)).abs() < 1e-11);
        let d = (1.0 - 0.5 * t / (0.5 * t).tan()) / (t * t);
        assert!((log_coefficient(t * t) - d).abs() < 1e-11);
    }

    #[test]
    fn compose_and_inverse() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20 {
            let (a, b, c) = (random_pose(&mut rng), random_pose(&mut rng), random_pose(&mut rng));
            let m = |p: &Pose| to_matrix(p);
            assert!((m(&compose(&a, &b)) - m(&a) * m(&b)).abs().max() < TOL);
            assert!(pose_close(&compose(&compose(&a, &b), &c), &compose(&a, &compose(&b, &c)), TOL));
            assert!(pose_close(&compose(&a, &inverse(&a)), &Pose::identity(), TOL));
            assert!((m(&inverse(&a)) - m(&a).try_inverse().unwrap()).abs().max() < TOL);
        }
    }

    #[test]
    fn interpolation_ends_and_midpoint() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for _ in 0..30 {
            let (a, b) = (random_pose(&mut rng), random_pose(&mut rng));
            assert!(pose_close(&interpolate(0.0, &a, &b), &a, TOL));
            assert!(pose_close(&interpolate(1.0, &a, &b), &b, TOL));
            // The midpoint m of the curve from a to b satisfies (m·a⁻¹)² = b·a⁻¹,
            // and lies at half the rotation angle from both ends.
            let m = interpolate(0.5, &a, &b);
            let half = m * a.inverse();
            assert!(pose_close(&(half * half), &(b * a.inverse()), TOL));
            let angle = |p: &Pose, q: &Pose| so3_log(&(p.rotation.inverse() * q.rotation)).norm();
            assert!((angle(&a, &m) - angle(&m, &b)).abs() < TOL);
            assert!((2.0 * angle(&a, &m) - angle(&a, &b)).abs() < TOL);
        }
    }

    #[test]
    fn geodesic_distance_is_a_symmetric_left_invariant_metric() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..30 {
            let (a, b, g) = (random_pose(&mut rng), random_pose(&mut rng), random_pose(&mut rng));
            let d = geodesic_distance(&a, &b);
            assert!(geodesic_distance(&a, &a).abs() < 1e-12);
            assert!((d - geodesic_distance(&b, &a)).abs() < TOL);
            assert!((d - geodesic_distance(&(g * a), &(g * b))).abs() < TOL);
        }
        // Closed form: a rotation by θ about z and a shift by (3, 4, 0).
        let a = Pose::identity();
        let b = Isometry3::new(Vector3::new(3.0, 4.0, 0.0), Vector3::z() * 0.7);
        assert!((geodesic_distance(&a, &b) - (0.49f64 + 25.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn gaussian_samples_have_the_requested_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mean = random_pose(&mut rng);
        let mut cov = Matrix6::from_diagonal(&Vector6::new(0.04, 0.01, 0.09, 0.02, 0.05, 0.03));
        cov[(0, 3)] = 0.01;
        cov[(3, 0)] = 0.01;
        let g = Se3Gaussian::new(mean, &cov).unwrap();
        let n = 20_000;
        let deltas: Vec<Twist> = (0..n).map(|_| log(&(g.sample(&mut rng) * mean.inverse()))).collect();
        let m: Twist = deltas.iter().sum::<Twist>() / n as f64;
        let c: Matrix6<f64> = deltas.iter().map(|d| (d - m) * (d - m).transpose()).sum::<Matrix6<f64>>() / n as f64;
        // Standard errors at n = 20 000: mean ≈ 0.3/141, covariance ≈ 0.09·√2/141.
        assert!(m.abs().max() < 0.01, "mean {m}");
        assert!((c - cov).abs().max() < 0.004, "covariance {c} vs {cov}");
        assert!(pose_close(&g.at(&Twist::zeros()), &mean, 1e-12));
        assert_eq!(Se3Gaussian::new(mean, &-cov), Err(Se3Error::NotPositiveDefinite));
    }

    #[test]
    fn gram_schmidt_builds_a_rotation_and_rejects_degenerate_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..30 {
            let a = Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0));
            let b = Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0));
            let r = gram_schmidt(&a, &b).unwrap().into_inner();
            assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            assert!((r.column(0) - a.normalize()).abs().max() < 1e-12);
            assert!(r.column(2).dot(&b).abs() < 1e-12, "b lies in the plane of the first two columns");
        }
        let x = Vector3::x();
        assert!(gram_schmidt(&x, &(x * 2.0)).is_err());
        assert!(gram_schmidt(&Vector3::zeros(), &x).is_err());
    }

    #[test]
    fn conversions_round_trip() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for _ in 0..30 {
            let p = random_pose(&mut rng);
            assert!(pose_close(&from_matrix(&to_matrix(&p)).unwrap(), &p, 1e-12));
            let (r, t) = to_rt(&p);
            assert!(pose_close(&from_rt(&r, &t).unwrap(), &p, 1e-12));
            let q = to_quaternion(&p.rotation);
            assert!(q[0] >= 0.0);
            let back = from_quaternion(q.map(|x| 3.0 * x)).unwrap();
            assert!(back.angle_to(&p.rotation) < 1e-12);
            assert!(from_rot6d(to_rot6d(&p.rotation)).unwrap().angle_to(&p.rotation) < 1e-12);
        }
        let mut bad = Matrix4::identity();
        bad[(0, 0)] = 1.1;
        assert!(matches!(from_matrix(&bad), Err(Se3Error::NotRotation { .. })));
        let mut reflection = Matrix4::identity();
        reflection[(2, 2)] = -1.0;
        assert!(matches!(from_matrix(&reflection), Err(Se3Error::NotRotation { .. })));
        let mut row = Matrix4::identity();
        row[(3, 0)] = 0.5;
        assert!(matches!(from_matrix(&row), Err(Se3Error::BadBottomRow { .. })));
        assert!(from_quaternion([0.0; 4]).is_err());
    }

    #[test]
    fn trajectory_distance_pads_the_shorter_and_averages() {
        let p = |x: f64| Pose::translation(x, 0.0, 0.0);
        let a = vec![vec![p(0.0)], vec![p(1.0)]];
        let b = vec![vec![p(0.0)], vec![p(0.5)], vec![p(2.0)]];
        // Steps: |0−0|, |1−0.5|, |1−2| (a padded with its last pose) → 1.5 / 3.
        assert!((trajectory_distance(&a, &b).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(trajectory_distance(&a, &a), Some(0.0));
        assert_eq!(trajectory_distance(&a, &[]), None);
        assert_eq!(trajectory_distance(&a, &[vec![p(0.0), p(0.0)]]), None);
    }
}
