//! The representation theory an SE(3)-Transformer is built from, computed in the
//! crate for any degree: real spherical harmonics, real Wigner D matrices, real
//! Clebsch–Gordan coefficients and the equivariant kernel basis of tensor-field
//! networks.
//!
//! Conventions: a degree-`l` feature has `2l + 1` components ordered `m = −l … l`;
//! spherical harmonics use e3nn's "component" normalisation (`Σₘ Yₗᵐ(x̂)² = 2l + 1`),
//! so `Y₁(x̂) = √3·(y, z, x)`; no Condon–Shortley phase. The Wigner D matrices are
//! *defined* by the harmonics (`Y(R x̂) = D(R) Y(x̂)`), and the Clebsch–Gordan
//! tensors by the D matrices (the invariant tensor of `D₁ ⊗ D₂ ⊗ D₃`), so the three
//! agree by construction whatever the harmonics' phase convention; the tests check
//! the defining identities.

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use tch::{Kind, Tensor};

/// `Yₗ` of the directions of `x [..., 3]`: `[..., 2l + 1]` (the dtype and device of `x`).
/// A zero vector has no direction: its harmonics are those of an arbitrary finite
/// direction, and callers must not rely on them (radial weights vanish there).
pub fn spherical_harmonics(l: usize, x: &Tensor) -> Tensor {
    spherical_harmonics_up_to(l, x).pop().expect("degree l is included")
}

/// `[Y₀, Y₁, …, Y_lmax]` of the directions of `x [..., 3]`, each `[..., 2l + 1]`.
///
/// Cartesian recurrences (no trigonometry): with `Cₘ + i·Sₘ = (x + i·y)ᵐ` and the
/// polynomial part `Qₗᵐ(z)` of the associated Legendre function,
/// `Q_m^m = (2m − 1)!!`, `Q_{m+1}^m = (2m + 1) z Q_m^m`,
/// `Qₗᵐ = ((2l − 1) z Qₗ₋₁ᵐ − (l + m − 1) Qₗ₋₂ᵐ) / (l − m)`, and
/// `Yₗᵐ = √(2l+1) · √((l−|m|)!/(l+|m|)!) · Qₗ^|m| · (1, √2·Cₘ, √2·S_|m|)` for m = 0, > 0, < 0.
pub fn spherical_harmonics_up_to(lmax: usize, x: &Tensor) -> Vec<Tensor> {
    let norm = x.square().sum_dim_intlist(-1, true, None::<Kind>).clamp_min(1e-24).sqrt();
    let u = x / norm;
    let (ux, uy, uz) = (u.select(-1, 0), u.select(-1, 1), u.select(-1, 2));
    // Cₘ, Sₘ for m = 0..=lmax.
    let mut c = vec![ux.ones_like()];
    let mut s = vec![ux.zeros_like()];
    for m in 1..=lmax {
        let (cm, sm) = {
            let (cp, sp) = (&c[m - 1], &s[m - 1]);
            (&ux * cp - &uy * sp, &ux * sp + &uy * cp)
        };
        c.push(cm);
        s.push(sm);
    }
    // q[m][l] = Qₗᵐ for l ≥ m.
    let mut q: Vec<Vec<Tensor>> = Vec::with_capacity(lmax + 1);
    for m in 0..=lmax {
        let double_factorial: f64 = (1..=m).map(|k| (2 * k - 1) as f64).product();
        let mut row = vec![ux.ones_like() * double_factorial];
        for l in m + 1..=lmax {
            let next = if l == m + 1 {
                &uz * &row[0] * (2 * m + 1) as f64
            } else {
                (&uz * &row[l - m - 1] * (2 * l - 1) as f64 - &row[l - m - 2] * (l + m - 1) as f64) / (l - m) as f64
            };
            row.push(next);
        }
        q.push(row);
    }
    (0..=lmax)
        .map(|l| {
            let components: Vec<Tensor> = (-(l as i64)..=l as i64)
                .map(|m| {
                    let a = m.unsigned_abs() as usize;
                    let ratio: f64 = ((l - a + 1)..=(l + a)).map(|k| k as f64).product();
                    let n = ((2 * l + 1) as f64 / ratio).sqrt();
                    let p = &q[a][l - a] * n;
                    match m.signum() {
                        0 => p,
                        1 => p * &c[a] * std::f64::consts::SQRT_2,
                        _ => p * &s[a] * std::f64::consts::SQRT_2,
                    }
                })
                .collect();
            Tensor::stack(&components, -1)
        })
        .collect()
}

/// Directions spread over the sphere (a Fibonacci lattice), `[n, 3]`, f64.
fn sphere_points(n: usize) -> Vec<Vector3<f64>> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            Vector3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

/// `Yₗ` at `points`, as a `[n, 2l + 1]` matrix (f64).
fn harmonics_matrix(l: usize, points: &[Vector3<f64>]) -> DMatrix<f64> {
    let flat: Vec<f64> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let x = Tensor::from_slice(&flat).reshape([points.len() as i64, 3]);
    let y = spherical_harmonics(l, &x).contiguous();
    let v: Vec<f64> = y.reshape([-1]).try_into().expect("f64");
    DMatrix::from_row_slice(points.len(), 2 * l + 1, &v)
}

/// The real Wigner D matrix `Dₗ(R)` `[(2l+1), (2l+1)]`: the matrix with
/// `Yₗ(R x̂) = Dₗ(R) Yₗ(x̂)` for every direction, found by least squares over
/// sphere points (exact up to rounding: the harmonics of degree l span a
/// (2l+1)-dimensional space that rotations map to itself).
pub fn wigner_d(l: usize, r: &Matrix3<f64>) -> DMatrix<f64> {
    let points = sphere_points(4 * (2 * l + 1));
    let turned: Vec<Vector3<f64>> = points.iter().map(|p| r * p).collect();
    let a = harmonics_matrix(l, &points);
    let b = harmonics_matrix(l, &turned);
    // B = A Dᵀ  →  Dᵀ = A⁺ B.
    let dt = a.svd(true, true).solve(&b, 1e-12).expect("full rank");
    dt.transpose()
}

/// Two rotations that generate a dense subgroup of SO(3): a tensor invariant
/// under both is invariant under all rotations.
fn generic_rotations() -> [Matrix3<f64>; 2] {
    [
        *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)), 1.1).matrix(),
        *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(-0.7, 0.2, 0.4)), 2.3).matrix(),
    ]
}

fn kron(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    a.kronecker(b)
}

/// The real Clebsch–Gordan tensor `C [2l₁+1, 2l₂+1, 2l₃+1]` (f64), or `None` when
/// `l₃` is outside `|l₁ − l₂| ..= l₁ + l₂`: the one invariant tensor of
/// `D_{l₁} ⊗ D_{l₂} ⊗ D_{l₃}`, so that `Σ_{ab} C[a,b,·] (D₁u)_a (D₂v)_b = D₃ Σ_{ab} C[a,b,·] u_a v_b`.
/// Unit Frobenius norm; its sign makes the first entry above 1e-9 in magnitude positive.
/// Computed once per process and cached.
pub fn clebsch_gordan(l1: usize, l2: usize, l3: usize) -> Option<Tensor> {
    if l3 < l1.abs_diff(l2) || l3 > l1 + l2 {
        return None;
    }
    static CACHE: OnceLock<Mutex<HashMap<(usize, usize, usize), Vec<f64>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let flat = {
        let mut c = cache.lock().unwrap_or_else(|p| p.into_inner());
        c.entry((l1, l2, l3)).or_insert_with(|| invariant_tensor(l1, l2, l3)).clone()
    };
    let dims = [2 * l1 + 1, 2 * l2 + 1, 2 * l3 + 1].map(|d| d as i64);
    Some(Tensor::from_slice(&flat).reshape(dims))
}

fn invariant_tensor(l1: usize, l2: usize, l3: usize) -> Vec<f64> {
    let n = (2 * l1 + 1) * (2 * l2 + 1) * (2 * l3 + 1);
    // Stack (D₁⊗D₂⊗D₃ − I) for both generic rotations; the invariant tensor spans
    // the null space of the stacked system's Gram matrix.
    let mut gram = DMatrix::<f64>::zeros(n, n);
    for r in generic_rotations() {
        let k = kron(&kron(&wigner_d(l1, &r), &wigner_d(l2, &r)), &wigner_d(l3, &r)) - DMatrix::identity(n, n);
        gram += k.transpose() * &k;
    }
    // The null vector by inverse iteration: the Gram matrix's smallest eigenvalue is
    // 0 and the next is of order 1, so a few solves converge to machine precision
    // (a full eigendecomposition of the up to 637 × 637 matrix took seconds).
    let lu = (gram + DMatrix::identity(n, n) * 1e-9).lu();
    let mut v = DVector::from_fn(n, |i, _| 1.0 + (i as f64 * 0.618).sin());
    for _ in 0..4 {
        v = lu.solve(&v).expect("regularised");
        v /= v.norm();
    }
    if let Some(first) = v.iter().find(|x| x.abs() > 1e-9)
        && *first < 0.0
    {
        v = -v;
    }
    v.iter().copied().collect()
}

/// The equivariant kernel basis of tensor-field networks for input degree `k` and
/// output degree `l`: for each `J` in `|l − k| ..= l + k`, `Q_J [2l+1, 2k+1, 2J+1]`
/// (the Clebsch–Gordan tensor of `(l, k, J)`), so that the basis kernel
/// `W_J(x) = Σ_m Q_J[·, ·, m] Y_J^m(x̂)` satisfies `W_J(R x) = D_l(R) W_J(x) D_k(R)ᵀ`.
pub fn kernel_basis(l: usize, k: usize) -> Vec<(usize, Tensor)> {
    (l.abs_diff(k)..=l + k).map(|j| (j, clebsch_gordan(l, k, j).expect("J in range"))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotation(axis: [f64; 3], angle: f64) -> Matrix3<f64> {
        *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::from(axis)), angle).matrix()
    }

    fn to_matrix(t: &Tensor) -> DMatrix<f64> {
        let s = t.size();
        let v: Vec<f64> = t.contiguous().reshape([-1]).try_into().unwrap();
        DMatrix::from_row_slice(s[0] as usize, s[1] as usize, &v)
    }

    fn points(n: i64, seed: i64) -> Tensor {
        crate::random::TestDraws::new(seed as u64).randn(&[n, 3])
    }

    #[test]
    fn harmonics_have_their_closed_forms_and_the_addition_theorem() {
        let x = points(50, 1);
        let u = &x / x.square().sum_dim_intlist(-1, true, None::<Kind>).sqrt();
        let y1 = spherical_harmonics(1, &x);
        let want = Tensor::stack(&[u.select(1, 1), u.select(1, 2), u.select(1, 0)], 1) * 3f64.sqrt();
        assert!((y1 - want).abs().max().double_value(&[]) < 1e-12);
        let z = u.select(1, 2);
        let y20 = spherical_harmonics(2, &x).select(1, 2);
        let want = (z.square() * 3.0 - 1.0) * (5f64.sqrt() / 2.0);
        assert!((y20 - want).abs().max().double_value(&[]) < 1e-12);
        // Σₘ Yₗᵐ(x̂)² = 2l + 1, and scaling x does not change the harmonics.
        for (l, y) in spherical_harmonics_up_to(6, &x).iter().enumerate() {
            let sum = y.square().sum_dim_intlist(-1, false, None::<Kind>);
            assert!((sum - (2 * l + 1) as f64).abs().max().double_value(&[]) < 1e-10, "l = {l}");
            assert!((spherical_harmonics(l, &(&x * 3.7)) - y).abs().max().double_value(&[]) < 1e-12);
        }
    }

    #[test]
    fn harmonics_of_different_degrees_and_orders_are_orthogonal() {
        // Mean over a dense, nearly uniform lattice ≈ the sphere average: ⟨YᵢYⱼ⟩ = δᵢⱼ.
        let p = sphere_points(20_000);
        let all: Vec<DMatrix<f64>> = (0..=4).map(|l| harmonics_matrix(l, &p)).collect();
        let stacked = DMatrix::from_fn(p.len(), 25, |i, j| {
            let (l, m) = ((j as f64).sqrt() as usize, j - ((j as f64).sqrt() as usize).pow(2));
            all[l][(i, m)]
        });
        let gram = stacked.transpose() * &stacked / p.len() as f64;
        assert!((gram - DMatrix::identity(25, 25)).abs().max() < 1e-3);
    }

    #[test]
    fn wigner_d_is_an_orthogonal_representation_that_turns_the_harmonics() {
        let (r1, r2) = (rotation([1.0, 2.0, -0.5], 0.7), rotation([-0.3, 0.1, 1.0], 2.9));
        let x = points(30, 2);
        for l in 0..=6 {
            let (d1, d2) = (wigner_d(l, &r1), wigner_d(l, &r2));
            let n = 2 * l + 1;
            assert!((&d1 * d1.transpose() - DMatrix::identity(n, n)).abs().max() < 1e-10, "orthogonal, l = {l}");
            assert!((wigner_d(l, &(r1 * r2)) - &d1 * &d2).abs().max() < 1e-10, "homomorphism, l = {l}");
            // nalgebra's slice is column-major: read row-major it is Rᵀ, and x Rᵀ = (R x)ᵀ.
            let rt = Tensor::from_slice(r1.as_slice()).reshape([3, 3]);
            let turned = x.matmul(&rt);
            let lhs = to_matrix(&spherical_harmonics(l, &turned));
            let rhs = to_matrix(&spherical_harmonics(l, &x)) * d1.transpose();
            assert!((lhs - rhs).abs().max() < 1e-10, "Y(Rx) = D Y(x), l = {l}");
        }
        assert!(
            (wigner_d(1, &r1) - {
                // In the (y, z, x) order of Y₁, D₁ is R with rows and columns permuted.
                let p = [1, 2, 0];
                DMatrix::from_fn(3, 3, |i, j| r1[(p[i], p[j])])
            })
            .abs()
            .max()
                < 1e-10
        );
    }

    #[test]
    fn clebsch_gordan_tensors_intertwine_and_follow_the_selection_rule() {
        let r = rotation([0.2, -1.0, 0.6], 1.9);
        for l1 in 0..=3 {
            for l2 in 0..=3 {
                for l3 in 0..=6 {
                    let Some(c) = clebsch_gordan(l1, l2, l3) else {
                        assert!(l3 < l1.abs_diff(l2) || l3 > l1 + l2);
                        continue;
                    };
                    let (n1, n2, n3) = (2 * l1 + 1, 2 * l2 + 1, 2 * l3 + 1);
                    let cm = to_matrix(&c.reshape([(n1 * n2) as i64, n3 as i64]));
                    let d12 = kron(&wigner_d(l1, &r), &wigner_d(l2, &r));
                    // C maps l₁⊗l₂ → l₃ equivariantly: Cᵀ (D₁⊗D₂) = D₃ Cᵀ.
                    let err = (cm.transpose() * &d12 - wigner_d(l3, &r) * cm.transpose()).abs().max();
                    assert!(err < 1e-9, "({l1}, {l2}, {l3}): {err}");
                    // Its columns are orthogonal with equal norms (Schur).
                    let g = cm.transpose() * &cm;
                    assert!((g - DMatrix::identity(n3, n3) / n3 as f64).abs().max() < 1e-9);
                }
            }
        }
        // (1, 1, 0) is the dot product, (1, 1, 1) the cross product (up to scale and sign).
        let dot = to_matrix(&clebsch_gordan(1, 1, 0).unwrap().reshape([3, 3]));
        assert!((dot.abs() - DMatrix::identity(3, 3) / 3f64.sqrt()).abs().max() < 1e-9);
        let cross = clebsch_gordan(1, 1, 1).unwrap();
        let antisym = (&cross + cross.permute([1, 0, 2])).abs().max().double_value(&[]);
        assert!(antisym < 1e-9, "antisymmetric in its inputs");
    }

    #[test]
    fn the_kernel_basis_is_equivariant() {
        let r = rotation([0.9, 0.4, -0.2], 2.2);
        let rt = Tensor::from_slice(r.as_slice()).reshape([3, 3]); // Rᵀ (see above)
        let x = points(10, 3);
        for l in 0..=3 {
            for k in 0..=3 {
                let (dl, dk) = (wigner_d(l, &r), wigner_d(k, &r));
                for (j, q) in kernel_basis(l, k) {
                    let w = |x: &Tensor| {
                        // [n, 2l+1, 2k+1]
                        Tensor::einsum("abm,nm->nab", &[&q, &spherical_harmonics(j, x)], None::<i64>)
                    };
                    let (w0, w1) = (w(&x), w(&x.matmul(&rt)));
                    for i in 0..10 {
                        let a = to_matrix(&w1.get(i));
                        let b = &dl * to_matrix(&w0.get(i)) * dk.transpose();
                        assert!((a - b).abs().max() < 1e-9, "l = {l}, k = {k}, J = {j}");
                    }
                }
            }
        }
    }
}
