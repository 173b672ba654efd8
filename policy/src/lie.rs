//! The SE(3) Lie toolkit on tch tensors: batched over any leading shape `[...]`,
//! for `Float` and `Double`, and differentiable with finite gradients at and near
//! zero rotation and near π.
//!
//! Conventions are those of `sim::se3`, and the two agree to 1e-9 in f64 (tested
//! in the `tests` crate):
//! - a pose is a homogeneous matrix `[..., 4, 4]` = `[[R, t], [0, 1]]`;
//! - a twist is `[..., 6]` = `(u, ω)`, translational part first (paper, appendix A);
//! - a quaternion is `[..., 4]` = `[w, x, y, z]`, returned with `w ≥ 0`;
//! - the 6-D rotation is `[..., 6]` = the first two columns of `R`, column after column.
//!
//! Every closed form that is 0/0 or cancels near zero rotation switches to its
//! series with `where`, and both branches are evaluated on safe inputs, so that the
//! branch not taken cannot send NaN back through autograd. `Log` goes through the
//! quaternion (Shepperd's choice of the best-conditioned of four formulas), which
//! is smooth up to π.

use tch::{Kind, Tensor};

pub use sim::se3::{SMALL_ANGLE, TINY_ANGLE};

/// The leading shape of `x`, with its last `trailing` dimensions removed.
fn leading(x: &Tensor, trailing: usize) -> Vec<i64> {
    let s = x.size();
    s[..s.len() - trailing].to_vec()
}

fn check_last(x: &Tensor, dims: &[i64], what: &str) {
    let s = x.size();
    debug_assert!(
        s.len() >= dims.len() && s[s.len() - dims.len()..] == *dims,
        "{what}: expected shape [..., {dims:?}], got {s:?}"
    );
}

fn dot(a: &Tensor, b: &Tensor) -> Tensor {
    (a * b).sum_dim_intlist(-1, false, None)
}

fn cross(a: &Tensor, b: &Tensor) -> Tensor {
    a.linalg_cross(b, -1)
}

/// `x` with two trailing unit dimensions, to scale `[..., 3, 3]` by a `[...]` tensor.
fn per_matrix(x: &Tensor) -> Tensor {
    x.unsqueeze(-1).unsqueeze(-1)
}

/// Horner evaluation of `c[0] + c[1]·x + c[2]·x² + …`.
fn poly(x: &Tensor, c: &[f64]) -> Tensor {
    let mut acc = x.zeros_like() + c[c.len() - 1];
    for &ci in c[..c.len() - 1].iter().rev() {
        acc = acc * x + ci;
    }
    acc
}

/// `x` where `keep`, else 1: a safe input for the closed form that is not taken.
fn safe(x: &Tensor, keep: &Tensor) -> Tensor {
    x.where_self(keep, &x.ones_like())
}

/// `A = sin θ/θ`, `B = (1 − cos θ)/θ²`, `C = (θ − sin θ)/θ³`, each `[...]`, for `θ² = t2`.
fn exp_coefficients(t2: &Tensor) -> (Tensor, Tensor, Tensor) {
    let tiny = t2.lt(TINY_ANGLE * TINY_ANGLE);
    let ts2 = safe(t2, &tiny.logical_not());
    let ts = ts2.sqrt();
    let s = (&ts * 0.5).sin();
    let a_closed = ts.sin() / &ts;
    let b_closed = &s * &s * 2.0 / &ts2;
    let a = poly(t2, &[1.0, -1.0 / 6.0, 1.0 / 120.0]).where_self(&tiny, &a_closed);
    let b = poly(t2, &[0.5, -1.0 / 24.0, 1.0 / 720.0]).where_self(&tiny, &b_closed);

    let small = t2.lt(SMALL_ANGLE * SMALL_ANGLE);
    let ts2 = safe(t2, &small.logical_not());
    let ts = ts2.sqrt();
    let c_closed = (&ts - ts.sin()) / (&ts2 * &ts);
    let c_series = poly(t2, &[1.0 / 6.0, -1.0 / 120.0, 1.0 / 5040.0, -1.0 / 362_880.0, 1.0 / 39_916_800.0]);
    let c = c_series.where_self(&small, &c_closed);
    (a, b, c)
}

/// `D = (1 − (θ/2)·cot(θ/2))/θ²`, `[...]`, of `V⁻¹ = I − ½[ω]× + D·[ω]×²`.
fn log_coefficient(t2: &Tensor) -> Tensor {
    let small = t2.lt(SMALL_ANGLE * SMALL_ANGLE);
    let ts2 = safe(t2, &small.logical_not());
    let half = ts2.sqrt() * 0.5;
    let closed = (1.0 - &half * half.cos() / half.sin()) / &ts2;
    let series = poly(t2, &[1.0 / 12.0, 1.0 / 720.0, 1.0 / 30_240.0, 1.0 / 1_209_600.0, 1.0 / 47_900_160.0]);
    series.where_self(&small, &closed)
}

/// `[ω]×`: `[..., 3]` → `[..., 3, 3]`, with `[ω]× v = ω × v`.
pub fn hat(w: &Tensor) -> Tensor {
    check_last(w, &[3], "hat");
    let (x, y, z) = (w.select(-1, 0), w.select(-1, 1), w.select(-1, 2));
    let o = x.zeros_like();
    let m = Tensor::stack(&[&o, &(-&z), &y, &z, &o, &(-&x), &(-&y), &x, &o], -1);
    let mut shape = leading(w, 1);
    shape.extend([3, 3]);
    m.reshape(shape)
}

fn eye3(like: &Tensor) -> Tensor {
    Tensor::eye(3, (like.kind(), like.device()))
}

/// Exp: so(3) → SO(3), `[..., 3]` → `[..., 3, 3]` (Rodrigues).
pub fn so3_exp(w: &Tensor) -> Tensor {
    check_last(w, &[3], "so3_exp");
    let (a, b, _) = exp_coefficients(&dot(w, w));
    let k = hat(w);
    let k2 = k.matmul(&k);
    eye3(w) + per_matrix(&a) * &k + per_matrix(&b) * k2
}

/// Log: SO(3) → so(3), `[..., 3, 3]` → `[..., 3]`, angle in [0, π].
pub fn so3_log(r: &Tensor) -> Tensor {
    check_last(r, &[3, 3], "so3_log");
    let q = matrix_to_quaternion(r);
    let w = q.select(-1, 0);
    let v = q.narrow(-1, 1, 3);
    let n2 = dot(&v, &v);
    let tiny = n2.lt(TINY_ANGLE * TINY_ANGLE);
    let ns = safe(&n2, &tiny.logical_not()).sqrt();
    let closed = ns.atan2(&w) * 2.0 / &ns;
    // Where n is tiny, w ≈ 1; elsewhere w may be 0 (angle π) and must not be divided by.
    let ws = w.where_self(&tiny, &w.ones_like());
    let r2 = &n2 / (&ws * &ws);
    let series = poly(&r2, &[1.0, -1.0 / 3.0, 1.0 / 5.0]) * 2.0 / &ws;
    v * series.where_self(&tiny, &closed).unsqueeze(-1)
}

/// Exp: se(3) → SE(3), `[..., 6]` → `[..., 4, 4]`.
pub fn exp(xi: &Tensor) -> Tensor {
    check_last(xi, &[6], "exp");
    let u = xi.narrow(-1, 0, 3);
    let w = xi.narrow(-1, 3, 3);
    let (a, b, c) = exp_coefficients(&dot(&w, &w));
    let k = hat(&w);
    let r = eye3(xi) + per_matrix(&a) * &k + per_matrix(&b) * k.matmul(&k);
    let wu = cross(&w, &u);
    let t = &u + b.unsqueeze(-1) * &wu + c.unsqueeze(-1) * cross(&w, &wu);
    from_rt(&r, &t)
}

/// Log: SE(3) → se(3), `[..., 4, 4]` → `[..., 6]` with `|ω| ≤ π`.
pub fn log(h: &Tensor) -> Tensor {
    let (r, t) = to_rt(h);
    let w = so3_log(&r);
    let d = log_coefficient(&dot(&w, &w));
    let wt = cross(&w, &t);
    let u = &t - &wt * 0.5 + d.unsqueeze(-1) * cross(&w, &wt);
    Tensor::cat(&[u, w], -1)
}

/// `a · b` (apply `b`, then `a`); the shapes broadcast.
pub fn compose(a: &Tensor, b: &Tensor) -> Tensor {
    a.matmul(b)
}

/// `h⁻¹ = [[Rᵀ, −Rᵀt], [0, 1]]`, `[..., 4, 4]`.
pub fn inverse(h: &Tensor) -> Tensor {
    let (r, t) = to_rt(h);
    let rt = r.transpose(-1, -2);
    let ti = -rt.matmul(&t.unsqueeze(-1)).squeeze_dim(-1);
    from_rt(&rt, &ti)
}

/// The paper's interpolation `F(s; a, b) = Exp(s · Log(b · a⁻¹)) · a`: `s` is
/// `[...]` (or any shape that broadcasts against the poses' leading shape), the
/// poses `[..., 4, 4]`.
pub fn interpolate(s: &Tensor, a: &Tensor, b: &Tensor) -> Tensor {
    let xi = log(&compose(b, &inverse(a))) * s.unsqueeze(-1);
    compose(&exp(&xi), a)
}

/// The paper's geodesic distance `sqrt(|Log(RᵀR̂)|² + |t̂ − t|²)`, `[...]`. Its
/// gradient at coincident poses is that of `sqrt` at 1e-30, finite.
pub fn geodesic_distance(a: &Tensor, b: &Tensor) -> Tensor {
    let (ra, ta) = to_rt(a);
    let (rb, tb) = to_rt(b);
    let w = so3_log(&ra.transpose(-1, -2).matmul(&rb));
    let dt = tb - ta;
    (dot(&w, &w) + dot(&dt, &dt)).clamp_min(1e-30).sqrt()
}

/// `Exp(L·ε) · μ` for the mean `μ` `[..., 4, 4]`, the Cholesky factor `L` of the
/// covariance `[6, 6]` or `[..., 6, 6]`, and a standard-normal `ε` `[..., 6]`.
pub fn gaussian_with_noise(mean: &Tensor, scale_tril: &Tensor, eps: &Tensor) -> Tensor {
    check_last(scale_tril, &[6, 6], "gaussian_with_noise scale_tril");
    let delta = scale_tril.matmul(&eps.unsqueeze(-1)).squeeze_dim(-1);
    compose(&exp(&delta), mean)
}

/// A draw from the Gaussian on SE(3) with mean `μ` `[..., 4, 4]` and covariance
/// `L·Lᵀ` (`L` `[6, 6]` or `[..., 6, 6]`), from torch's generator (seed it with
/// `tch::manual_seed`, or pass explicit noise to [`gaussian_with_noise`]).
pub fn sample_gaussian(mean: &Tensor, scale_tril: &Tensor) -> Tensor {
    let mut shape = leading(mean, 2);
    shape.push(6);
    let eps = Tensor::randn(shape, (mean.kind(), mean.device()));
    gaussian_with_noise(mean, scale_tril, &eps)
}

/// The rotation `[..., 3, 3]` whose columns are `a/|a|`, the normalised part of
/// `b` orthogonal to it, and their cross product; `a`, `b` are `[..., 3]`. Norms are
/// floored at 1e-12, so a degenerate pair gives a finite (but meaningless) matrix.
pub fn gram_schmidt(a: &Tensor, b: &Tensor) -> Tensor {
    check_last(a, &[3], "gram_schmidt a");
    let norm = |x: &Tensor| dot(x, x).clamp_min(1e-24).sqrt().unsqueeze(-1);
    let c0 = a / norm(a);
    let bp = b - &c0 * dot(&c0, b).unsqueeze(-1);
    let c1 = &bp / norm(&bp);
    let c2 = cross(&c0, &c1);
    Tensor::stack(&[c0, c1, c2], -1)
}

/// `[..., 4, 4]` from `R` `[..., 3, 3]` and `t` `[..., 3]`.
pub fn from_rt(r: &Tensor, t: &Tensor) -> Tensor {
    check_last(r, &[3, 3], "from_rt R");
    check_last(t, &[3], "from_rt t");
    let top = Tensor::cat(&[r.shallow_clone(), t.unsqueeze(-1)], -1);
    let mut shape = leading(&top, 2);
    shape.extend([1, 4]);
    let bottom =
        Tensor::from_slice(&[0.0f64, 0.0, 0.0, 1.0]).to_kind(r.kind()).to_device(r.device()).expand(shape, false);
    Tensor::cat(&[top, bottom], -2)
}

/// `(R [..., 3, 3], t [..., 3])` of `[..., 4, 4]`.
pub fn to_rt(h: &Tensor) -> (Tensor, Tensor) {
    check_last(h, &[4, 4], "to_rt");
    let top = h.narrow(-2, 0, 3);
    (top.narrow(-1, 0, 3), top.select(-1, 3))
}

/// `[w, x, y, z]` `[..., 4]` (any non-zero length) → `R` `[..., 3, 3]`.
pub fn quaternion_to_matrix(q: &Tensor) -> Tensor {
    check_last(q, &[4], "quaternion_to_matrix");
    let q = q / dot(q, q).clamp_min(1e-24).sqrt().unsqueeze(-1);
    let (w, x, y, z) = (q.select(-1, 0), q.select(-1, 1), q.select(-1, 2), q.select(-1, 3));
    let one = w.ones_like();
    let m = Tensor::stack(
        &[
            &one - (&y * &y + &z * &z) * 2.0,
            (&x * &y - &z * &w) * 2.0,
            (&x * &z + &y * &w) * 2.0,
            (&x * &y + &z * &w) * 2.0,
            &one - (&x * &x + &z * &z) * 2.0,
            (&y * &z - &x * &w) * 2.0,
            (&x * &z - &y * &w) * 2.0,
            (&y * &z + &x * &w) * 2.0,
            &one - (&x * &x + &y * &y) * 2.0,
        ],
        -1,
    );
    let mut shape = leading(&q, 1);
    shape.extend([3, 3]);
    m.reshape(shape)
}

/// `R` `[..., 3, 3]` → `[w, x, y, z]` `[..., 4]` with `w ≥ 0`, by Shepperd's method:
/// of the four formulas, each divides by `sqrt` of one of `1 ± R00 ± R11 ± R22`,
/// and the largest of those (≥ 1 for a rotation) is taken.
pub fn matrix_to_quaternion(r: &Tensor) -> Tensor {
    check_last(r, &[3, 3], "matrix_to_quaternion");
    let e = |i: i64, j: i64| r.select(-2, i).select(-1, j);
    let (r00, r11, r22) = (e(0, 0), e(1, 1), e(2, 2));
    let (r01, r02, r10, r12, r20, r21) = (e(0, 1), e(0, 2), e(1, 0), e(1, 2), e(2, 0), e(2, 1));
    let t0 = 1.0 + &r00 + &r11 + &r22;
    let t1 = 1.0 + &r00 - &r11 - &r22;
    let t2 = 1.0 - &r00 + &r11 - &r22;
    let t3 = 1.0 - &r00 - &r11 + &r22;
    let cands = Tensor::stack(
        &[
            Tensor::stack(&[&t0, &(&r21 - &r12), &(&r02 - &r20), &(&r10 - &r01)], -1),
            Tensor::stack(&[&(&r21 - &r12), &t1, &(&r01 + &r10), &(&r02 + &r20)], -1),
            Tensor::stack(&[&(&r02 - &r20), &(&r01 + &r10), &t2, &(&r12 + &r21)], -1),
            Tensor::stack(&[&(&r10 - &r01), &(&r02 + &r20), &(&r12 + &r21), &t3], -1),
        ],
        -2,
    ); // [..., 4 candidates, 4]
    let ts = Tensor::stack(&[t0, t1, t2, t3], -1); // [..., 4]
    let cands = cands * (ts.clamp_min(1e-12).sqrt().reciprocal() * 0.5).unsqueeze(-1);
    let mut shape = leading(r, 2);
    shape.extend([1, 4]);
    let best = ts.argmax(-1, true).unsqueeze(-1).expand(shape, false);
    let q = cands.gather(-2, &best, false).squeeze_dim(-2);
    let sign = q.select(-1, 0).lt(0.0).to_kind(q.kind()) * -2.0 + 1.0;
    q * sign.unsqueeze(-1)
}

/// The first two columns of `R` `[..., 3, 3]`, `[..., 6]`.
pub fn matrix_to_rot6d(r: &Tensor) -> Tensor {
    check_last(r, &[3, 3], "matrix_to_rot6d");
    Tensor::cat(&[r.select(-1, 0), r.select(-1, 1)], -1)
}

/// `[..., 6]` → `R` `[..., 3, 3]` by Gram–Schmidt on the two 3-vectors.
pub fn rot6d_to_matrix(r6: &Tensor) -> Tensor {
    check_last(r6, &[6], "rot6d_to_matrix");
    gram_schmidt(&r6.narrow(-1, 0, 3), &r6.narrow(-1, 3, 3))
}

/// The identity pose `[..., 4, 4]` for the given leading shape.
pub fn identity(leading_shape: &[i64], options: (Kind, tch::Device)) -> Tensor {
    let mut shape = leading_shape.to_vec();
    shape.extend([4, 4]);
    Tensor::eye(4, options).expand(shape, false).contiguous()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;
    use tch::Device;

    const F64: (Kind, Device) = (Kind::Double, Device::Cpu);

    fn max_abs(x: &Tensor) -> f64 {
        x.abs().max().double_value(&[])
    }

    /// Twists `[n, 6]` whose angles include 0, below 1e-6, the series thresholds and within 1e-4 of π.
    fn edge_twists(kind: Kind) -> Tensor {
        let mut draws = crate::random::TestDraws::new(11);
        let angles = [
            0.0,
            1e-12,
            3e-7,
            9e-7,
            TINY_ANGLE * 0.99,
            TINY_ANGLE * 1.01,
            SMALL_ANGLE * 0.999,
            SMALL_ANGLE * 1.001,
            0.5,
            1.5,
            2.5,
            PI - 1e-4,
            PI - 3e-5,
            PI - 1e-6,
        ];
        let n = angles.len() as i64 + 30;
        let axis = draws.randn(&[n, 3]);
        let axis = &axis / dot(&axis, &axis).sqrt().unsqueeze(-1);
        let random = draws.rand(&[30]) * PI;
        let theta = Tensor::cat(&[Tensor::from_slice(&angles), random], 0);
        let u = draws.rand(&[n, 3]) * 4.0 - 2.0;
        Tensor::cat(&[u, axis * theta.unsqueeze(-1)], -1).to_kind(kind)
    }

    #[test]
    fn exp_matches_the_matrix_exponential() {
        let xi = edge_twists(Kind::Double);
        let g = Tensor::zeros([xi.size()[0], 4, 4], F64);
        g.narrow(-2, 0, 3).narrow(-1, 0, 3).copy_(&hat(&xi.narrow(-1, 3, 3)));
        g.narrow(-2, 0, 3).select(-1, 3).copy_(&xi.narrow(-1, 0, 3));
        assert!(max_abs(&(exp(&xi) - g.linalg_matrix_exp())) < 1e-9);
    }

    #[test]
    fn log_inverts_exp_in_f64_and_f32() {
        for (kind, tol) in [(Kind::Double, 1e-12), (Kind::Float, 2e-6)] {
            let xi = edge_twists(kind);
            let h = exp(&xi);
            assert!(max_abs(&(log(&h) - &xi)) < tol, "{kind:?}");
            assert!(max_abs(&(exp(&log(&h)) - &h)) < tol, "{kind:?}");
            assert_eq!(h.kind(), kind);
        }
    }

    #[test]
    fn batched_over_any_leading_shape() {
        let xi = edge_twists(Kind::Double).narrow(0, 0, 24).reshape([2, 3, 4, 6]);
        let h = exp(&xi);
        assert_eq!(h.size(), [2, 3, 4, 4, 4]);
        assert_eq!(log(&h).size(), [2, 3, 4, 6]);
        assert_eq!(geodesic_distance(&h, &h).size(), [2, 3, 4]);
        // Each element equals its own unbatched evaluation.
        let one = exp(&xi.get(1).get(2).get(3));
        assert!(max_abs(&(one - h.get(1).get(2).get(3))) < 1e-15);
        let id = identity(&[2, 3], F64);
        assert!(max_abs(&(compose(&id.unsqueeze(2), &h) - &h)) < 1e-15);
    }

    #[test]
    fn inverse_interpolation_and_distance() {
        let xi = edge_twists(Kind::Double);
        let (a, b) = (exp(&xi), exp(&xi.flip([0])));
        assert!(max_abs(&(compose(&a, &inverse(&a)) - identity(&[xi.size()[0]], F64))) < 1e-12);
        let s = |v: f64| Tensor::from(v).to_kind(Kind::Double);
        assert!(max_abs(&(interpolate(&s(0.0), &a, &b) - &a)) < 1e-9);
        assert!(max_abs(&(interpolate(&s(1.0), &a, &b) - &b)) < 1e-9);
        let m = interpolate(&s(0.5), &a, &b);
        let half = compose(&m, &inverse(&a));
        assert!(max_abs(&(compose(&half, &half) - compose(&b, &inverse(&a)))) < 1e-9);
        let d = geodesic_distance(&a, &b);
        assert!(max_abs(&(&d - geodesic_distance(&b, &a))) < 1e-9);
        let g = exp(&edge_twists(Kind::Double).roll([7], [0]));
        assert!(max_abs(&(&d - geodesic_distance(&compose(&g, &a), &compose(&g, &b)))) < 1e-9);
    }

    #[test]
    fn conversions_round_trip() {
        let r = so3_exp(&edge_twists(Kind::Double).narrow(-1, 3, 3));
        let q = matrix_to_quaternion(&r);
        assert!(q.select(-1, 0).ge(0.0).all().int64_value(&[]) == 1);
        assert!(max_abs(&(quaternion_to_matrix(&(&q * 2.5)) - &r)) < 1e-12);
        assert!(max_abs(&(rot6d_to_matrix(&matrix_to_rot6d(&r)) - &r)) < 1e-12);
        let t = Tensor::rand([r.size()[0], 3], F64);
        let (r2, t2) = to_rt(&from_rt(&r, &t));
        assert!(max_abs(&(r2 - &r)) == 0.0 && max_abs(&(t2 - t)) == 0.0);
        let gs = gram_schmidt(&Tensor::randn([50, 3], F64), &Tensor::randn([50, 3], F64));
        let err = gs.transpose(-1, -2).matmul(&gs) - Tensor::eye(3, F64);
        assert!(max_abs(&err) < 1e-12);
        assert!(max_abs(&(gs.det() - 1.0)) < 1e-12);
    }

    #[test]
    fn gaussian_samples_have_the_requested_moments() {
        let n = 20_000;
        let mean = exp(&Tensor::from_slice(&[0.2, -0.1, 0.3, 0.5, 1.0, -2.0]));
        let sigma = Tensor::from_slice(&[0.2, 0.1, 0.3, 0.15, 0.2, 0.1]);
        // The noise `sample_gaussian` would draw, from this test's own stream.
        let eps = crate::random::TestDraws::new(3).randn(&[n, 6]);
        let samples = gaussian_with_noise(&mean.expand([n, 4, 4], false), &sigma.diag(0), &eps);
        assert_eq!(sample_gaussian(&mean.expand([n, 4, 4], false), &sigma.diag(0)).size(), [n, 4, 4]);
        let delta = log(&compose(&samples, &inverse(&mean)));
        assert!(max_abs(&delta.mean_dim(0, false, None)) < 0.01);
        let std = delta.std_dim(0, true, false);
        assert!(max_abs(&(std - sigma)) < 0.005);
    }

    /// Central differences of `f` at `x` against autograd, in f64.
    fn check_gradient(f: impl Fn(&Tensor) -> Tensor, x: &Tensor, what: &str) {
        let x = x.to_kind(Kind::Double).detach().set_requires_grad(true);
        let y = f(&x).flatten(0, -1);
        let h = 1e-6;
        for i in 0..y.size()[0] {
            let g = Tensor::run_backward(&[y.get(i)], &[&x], true, false).pop().unwrap();
            assert!(g.isfinite().all().int64_value(&[]) == 1, "{what}: non-finite gradient {g:?}");
            for j in 0..x.size()[0] {
                let step = Tensor::zeros_like(&x).index_fill(0, &Tensor::from_slice(&[j]), h);
                let fd = tch::no_grad(|| {
                    (f(&(&x + &step)).flatten(0, -1).get(i) - f(&(&x - &step)).flatten(0, -1).get(i)) / (2.0 * h)
                });
                let (a, n) = (g.double_value(&[j]), fd.double_value(&[]));
                assert!(
                    (a - n).abs() < 1e-6 * (1.0 + n.abs()),
                    "{what}: d y{i} / d x{j}: autograd {a}, finite difference {n}"
                );
            }
        }
    }

    #[test]
    fn exp_and_log_gradients_match_finite_differences() {
        let axis = [0.48, -0.6, 0.64];
        for angle in [0.0, 1e-7, 0.05, 1.3, PI - 1e-3] {
            let w = axis.map(|a| a * angle);
            let xi = Tensor::from_slice(&[0.3, -0.7, 0.2, w[0], w[1], w[2]]);
            check_gradient(exp, &xi, &format!("Exp at angle {angle}"));
            // Log along the manifold: δ ↦ Log(Exp(δ)·H) at δ = 0.
            let h = exp(&xi);
            check_gradient(|d| log(&compose(&exp(d), &h)), &Tensor::zeros([6], F64), &format!("Log at angle {angle}"));
        }
    }

    #[test]
    fn gradients_are_finite_at_the_identity_and_near_pi_in_f32() {
        for angle in [0.0f32, 1e-8, 3.14155] {
            let xi = Tensor::from_slice(&[0.1f32, 0.0, -0.2, 0.0, angle, 0.0]).set_requires_grad(true);
            let h = exp(&xi);
            let loss = log(&h).sum(None)
                + geodesic_distance(&h, &h.detach()).sum(None)
                + matrix_to_quaternion(&h.narrow(-2, 0, 3).narrow(-1, 0, 3)).sum(None);
            loss.backward();
            let g = xi.grad();
            assert!(g.isfinite().all().int64_value(&[]) == 1, "angle {angle}: {g:?}");
        }
        // Exactly π: the quaternion's w is exactly 0.
        for kind in [Kind::Float, Kind::Double] {
            let r = Tensor::from_slice(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0])
                .reshape([3, 3])
                .to_kind(kind)
                .set_requires_grad(true);
            let w = so3_log(&r);
            assert!(max_abs(&(w.abs() - Tensor::from_slice(&[PI, 0.0, 0.0]).to_kind(kind))) < 1e-6);
            w.sum(None).backward();
            assert!(r.grad().isfinite().all().int64_value(&[]) == 1, "{kind:?} at π: {:?}", r.grad());
        }
    }
}
