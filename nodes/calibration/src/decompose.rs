//! Decomposition of a calibration matrix into rotation, non-orthogonality and scale.
//!
//! Convention (fixed, documented in calibration.json's `decomposition.convention`):
//! `A = Q·R`, the QR factorisation with positive diagonal of R, with
//! - `Q = Rz(γ)·Ry(β)·Rx(α)` (paper Eq. 3): `β = −asin Q31`, `α = atan2(Q32, Q33)`,
//!   `γ = atan2(Q21, Q11)`;
//! - `R = U·diag(k)`: `k = diag(R)` the scale factors applied to U, V, W, and U unit upper
//!   triangular whose entries are the tangents of the non-orthogonality angles
//!   `atan(R12/R22)`, `atan(R13/R33)`, `atan(R23/R33)`.
//!
//! When det A < 0 (a left-handed sensor frame) Q would be improper; the reflection is moved into
//! the last scale factor, which is then negative, and `reflection` is set.

use geomag_messages::Decomposition;
use nalgebra::Matrix3;

/// The convention string written beside the numbers.
pub const CONVENTION: &str =
    "A = Q·R (QR, diag R > 0); Q = Rz(gamma)·Ry(beta)·Rx(alpha); R = U·diag(scale), U unit upper triangular with U12 = tan(n12), U13 = tan(n13), U23 = tan(n23); det A < 0: reflection, scale[2] < 0";

fn to_matrix(a: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| a[i][j])
}

fn from_matrix(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

/// Rotation about X by `a` radians.
pub fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about Y by `a` radians.
pub fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about Z by `a` radians.
pub fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Composes a matrix from its decomposition (the inverse of [`decompose`]).
pub fn compose(d: &Decomposition) -> [[f64; 3]; 3] {
    let q =
        rz(d.gamma_deg.to_radians()) * ry(d.beta_deg.to_radians()) * rx(d.alpha_deg.to_radians());
    let [n12, n13, n23] = d.non_orthogonality_deg.map(|a| a.to_radians().tan());
    let u = Matrix3::new(1.0, n12, n13, 0.0, 1.0, n23, 0.0, 0.0, 1.0);
    let k = Matrix3::from_diagonal(&d.scale.into());
    from_matrix(&(q * u * k))
}

/// Decomposes a matrix. A singular or non-finite matrix gives NaN fields.
pub fn decompose(a: &[[f64; 3]; 3]) -> Decomposition {
    let m = to_matrix(a);
    let nan = Decomposition {
        scale: [f64::NAN; 3],
        alpha_deg: f64::NAN,
        beta_deg: f64::NAN,
        gamma_deg: f64::NAN,
        non_orthogonality_deg: [f64::NAN; 3],
        reflection: false,
    };
    if !m.iter().all(|x| x.is_finite()) || m.determinant() == 0.0 {
        return nan;
    }
    let qr = m.qr();
    let (mut q, mut r) = (qr.q(), qr.r());
    // Make diag(R) positive: flip row i of R and column i of Q together.
    for i in 0..3 {
        if r[(i, i)] < 0.0 {
            r.row_mut(i).neg_mut();
            q.column_mut(i).neg_mut();
        }
    }
    let reflection = q.determinant() < 0.0;
    if reflection {
        q.column_mut(2).neg_mut();
        r.row_mut(2).neg_mut();
    }
    let beta = -q[(2, 0)].clamp(-1.0, 1.0).asin();
    let alpha = q[(2, 1)].atan2(q[(2, 2)]);
    let gamma = q[(1, 0)].atan2(q[(0, 0)]);
    Decomposition {
        scale: [r[(0, 0)], r[(1, 1)], r[(2, 2)]],
        alpha_deg: alpha.to_degrees(),
        beta_deg: beta.to_degrees(),
        gamma_deg: gamma.to_degrees(),
        non_orthogonality_deg: [
            (r[(0, 1)] / r[(1, 1)]).atan().to_degrees(),
            (r[(0, 2)] / r[(2, 2)]).atan().to_degrees(),
            (r[(1, 2)] / r[(2, 2)]).atan().to_degrees(),
        ],
        reflection,
    }
}

/// 1-σ standard errors of a decomposition's numbers (same units: scale dimensionless, angles
/// in degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecompositionStdError {
    /// Of the scale factors.
    pub scale: [f64; 3],
    /// Of α (degrees).
    pub alpha_deg: f64,
    /// Of β (degrees).
    pub beta_deg: f64,
    /// Of γ (degrees).
    pub gamma_deg: f64,
    /// Of the non-orthogonality angles (degrees).
    pub non_orthogonality_deg: [f64; 3],
}

/// The decomposition's numbers in a fixed order: scale ×3, α, β, γ, non-orthogonality ×3.
fn parameters(d: &Decomposition) -> [f64; 9] {
    let [k1, k2, k3] = d.scale;
    let [n1, n2, n3] = d.non_orthogonality_deg;
    [k1, k2, k3, d.alpha_deg, d.beta_deg, d.gamma_deg, n1, n2, n3]
}

/// Standard errors of [`decompose`]'s numbers by linear propagation of the matrix's
/// covariance: `var(p) = Σ_rows J_row·C_row·J_rowᵀ`, the rows (components X, Y, Z) being
/// fitted independently, `C_row` the slope block of `covariance[row]` (over m1, m2, m3, offset)
/// and J the Jacobian of the decomposition by central differences. NaN where the covariance
/// is unknown or the matrix singular.
pub fn std_errors(a: &[[f64; 3]; 3], covariance: &[[[f64; 4]; 4]; 3]) -> DecompositionStdError {
    // Matrix coefficients are near 1: a step of 1e-6 balances truncation and rounding.
    const STEP: f64 = 1e-6;
    let mut variance = [0.0_f64; 9];
    for row in 0..3 {
        let mut jacobian = [[0.0_f64; 3]; 9];
        for col in 0..3 {
            let (mut up, mut down) = (*a, *a);
            up[row][col] += STEP;
            down[row][col] -= STEP;
            let (pu, pd) = (parameters(&decompose(&up)), parameters(&decompose(&down)));
            for (i, j) in jacobian.iter_mut().enumerate() {
                let mut diff = pu[i] - pd[i];
                // Angles (α, β, γ) may wrap at ±180°.
                if (3..6).contains(&i) {
                    diff = (diff + 180.0).rem_euclid(360.0) - 180.0;
                }
                j[col] = diff / (2.0 * STEP);
            }
        }
        let c = &covariance[row];
        for (i, j) in jacobian.iter().enumerate() {
            for p in 0..3 {
                for q in 0..3 {
                    variance[i] += j[p] * c[p][q] * j[q];
                }
            }
        }
    }
    let se = variance.map(|v| v.max(0.0).sqrt());
    DecompositionStdError {
        scale: [se[0], se[1], se[2]],
        alpha_deg: se[3],
        beta_deg: se[4],
        gamma_deg: se[5],
        non_orthogonality_deg: [se[6], se[7], se[8]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Linear propagation agrees with the spread of decompositions of matrices drawn with the
    /// given covariance (small errors: the linear regime).
    #[test]
    fn standard_errors_match_the_spread_of_perturbed_decompositions() {
        let a = compose(&decomposition(
            [1.021, 0.987, 1.012],
            [2.3, -3.1, 15.0],
            [0.15, -0.08, 0.12],
        ));
        // Independent coefficient errors of 1e-3 (rows) with some correlation in row 1.
        let mut covariance = [[[0.0; 4]; 4]; 3];
        for (r, c) in covariance.iter_mut().enumerate() {
            for i in 0..3 {
                c[i][i] = 1e-6 * (1.0 + r as f64);
            }
        }
        covariance[1][0][1] = 0.5e-6;
        covariance[1][1][0] = 0.5e-6;
        let se = std_errors(&a, &covariance);
        // A deterministic sample: the ± unit directions of each row's covariance factor
        // reproduce the covariance exactly, so their spread is the linear prediction.
        let mut sum_sq = [0.0_f64; 9];
        let mut count = 0.0;
        for row in 0..3 {
            let block = Matrix3::from_fn(|i, j| covariance[row][i][j]);
            let l = block.cholesky().expect("positive definite").l();
            for k in 0..3 {
                for sign in [-1.0, 1.0] {
                    let mut b = a;
                    for col in 0..3 {
                        // Scaled by √3 so that the 6 points of a row carry its full variance.
                        b[row][col] += sign * 3f64.sqrt() * l[(col, k)];
                    }
                    let (pb, pa) = (parameters(&decompose(&b)), parameters(&decompose(&a)));
                    for i in 0..9 {
                        sum_sq[i] += (pb[i] - pa[i]).powi(2);
                    }
                    count += 1.0;
                }
            }
        }
        // Each row's 6 points hold that row's variance; the rows add.
        let spread: Vec<f64> = sum_sq.iter().map(|s| (s * 3.0 / count).sqrt()).collect();
        let predicted = parameters(&Decomposition {
            scale: se.scale,
            alpha_deg: se.alpha_deg,
            beta_deg: se.beta_deg,
            gamma_deg: se.gamma_deg,
            non_orthogonality_deg: se.non_orthogonality_deg,
            reflection: false,
        });
        for i in 0..9 {
            assert!(
                (spread[i] - predicted[i]).abs() <= 0.02 * predicted[i] + 1e-9,
                "parameter {i}: spread {} vs predicted {}",
                spread[i],
                predicted[i]
            );
        }
        assert!(se.gamma_deg > 0.01 && se.gamma_deg < 0.2, "{se:?}");
    }

    fn decomposition(
        scale: [f64; 3],
        angles: [f64; 3],
        non_orthogonality_deg: [f64; 3],
    ) -> Decomposition {
        Decomposition {
            scale,
            alpha_deg: angles[0],
            beta_deg: angles[1],
            gamma_deg: angles[2],
            non_orthogonality_deg,
            reflection: scale[2] < 0.0,
        }
    }

    fn assert_close(a: f64, b: f64, eps: f64, what: &str) {
        assert!((a - b).abs() <= eps, "{what}: {a} vs {b}");
    }

    #[test]
    fn known_angles_scales_and_shear_decompose_to_themselves() {
        let cases = [
            ([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            ([0.98, 1.02, 1.005], [1.5, -3.5, 15.0], [0.2, -0.5, 0.8]),
            ([0.9, 1.1, 0.95], [-30.0, 29.0, -30.0], [1.0, -1.0, 0.5]),
            ([1.03, 0.97, 1.0], [12.0, -8.0, 170.0], [0.0, 0.3, -0.9]),
            ([1.0, 1.0, -1.0], [2.0, 1.0, 5.0], [0.1, 0.1, 0.1]),
        ];
        for (scale, angles, shear) in cases {
            let want = decomposition(scale, angles, shear);
            let got = decompose(&compose(&want));
            assert_eq!(got.reflection, want.reflection);
            for i in 0..3 {
                assert_close(got.scale[i], want.scale[i], 1e-9, "scale");
                assert_close(
                    got.non_orthogonality_deg[i],
                    want.non_orthogonality_deg[i],
                    1e-9,
                    "shear",
                );
            }
            assert_close(got.alpha_deg, want.alpha_deg, 1e-9, "alpha");
            assert_close(got.beta_deg, want.beta_deg, 1e-9, "beta");
            assert_close(got.gamma_deg, want.gamma_deg, 1e-9, "gamma");
        }
    }

    #[test]
    fn compose_decompose_compose_round_trips() {
        let matrices = [
            [
                [0.9571, -0.2590, 0.0611],
                [0.2569, 0.9660, 0.0173],
                [-0.0612, 0.0010, 0.9983],
            ],
            [
                [0.98343, -0.15473, 0.02738],
                [0.16680, 0.98792, -0.00499],
                [-0.00673, -0.01181, 0.99619],
            ],
            [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]],
        ];
        for a in matrices {
            let back = compose(&decompose(&a));
            for i in 0..3 {
                for j in 0..3 {
                    assert_close(back[i][j], a[i][j], 1e-12, "element");
                }
            }
        }
        assert!(decompose(&matrices[2]).reflection);
    }

    #[test]
    fn a_singular_matrix_decomposes_to_nan() {
        let d = decompose(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]);
        assert!(d.scale[0].is_nan());
    }
}
