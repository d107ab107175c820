//! Hyperelastic laws of the biofilm (paper eq. 1) as small pure functions
//! of the displacement gradient H = F − I: strain energy W, first
//! Piola–Kirchhoff stress P = ∂W/∂F and its tangent A = ∂P/∂F. `D` = 2 is
//! plane strain. The strain is formed from H, not from F: E = ½(FᵀF − I)
//! computed from F loses the digits of a small strain (with |E| ~ 1e-5, the
//! stress would carry a relative error of 1e-11, and so would every
//! residual built on it).

pub type Mat<const D: usize> = [[f64; D]; D];
/// A[i][J][k][L] = ∂P_iJ/∂F_kL.
pub type Tangent<const D: usize> = [[[[f64; D]; D]; D]; D];

/// Lamé parameters from Young's modulus and Poisson's ratio.
pub fn lame(young: f64, poisson: f64) -> (f64, f64) {
    let lambda = young * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson));
    let mu = young / (2.0 * (1.0 + poisson));
    (lambda, mu)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    /// W = λ/2 (tr E)² + μ tr(E²), E = ½(FᵀF − I).
    StVenantKirchhoff { lambda: f64, mu: f64 },
    /// W = μ/2 (tr C − 3) − μ ln J + λ/2 (ln J)².
    NeoHooke { lambda: f64, mu: f64 },
}

fn inverse<const D: usize>(f: &Mat<D>) -> Mat<D> {
    crate::fem::element::invert(f).1
}

impl Law {
    /// The law of a case's material (`law`, Young's modulus, Poisson ratio).
    pub fn of_material(m: &crate::case::Material) -> Law {
        let (lambda, mu) = lame(m.young, m.poisson);
        match m.law {
            Some(crate::case::SolidLaw::NeoHooke) => Law::NeoHooke { lambda, mu },
            _ => Law::StVenantKirchhoff { lambda, mu },
        }
    }

    /// Strain energy per reference volume. Non-finite for J ≤ 0 (Neo-Hooke).
    pub fn energy<const D: usize>(&self, h: &Mat<D>) -> f64 {
        let e = green_lagrange(h);
        let tr: f64 = (0..D).map(|i| e[i][i]).sum();
        match *self {
            Law::StVenantKirchhoff { lambda, mu } => {
                let ee: f64 = (0..D)
                    .flat_map(|i| (0..D).map(move |j| (i, j)))
                    .map(|(i, j)| e[i][j] * e[i][j])
                    .sum();
                0.5 * lambda * tr * tr + mu * ee
            }
            Law::NeoHooke { lambda, mu } => {
                // tr C − D = 2 tr E.
                let lnj = ln_det(h);
                mu * tr - mu * lnj + 0.5 * lambda * lnj * lnj
            }
        }
    }

    /// First Piola–Kirchhoff stress P(F), F = I + H.
    pub fn stress<const D: usize>(&self, h: &Mat<D>) -> Mat<D> {
        let mut p = [[0.0; D]; D];
        match *self {
            Law::StVenantKirchhoff { .. } => {
                // P = F S = S + H S.
                let s = self.pk2_svk(h);
                for i in 0..D {
                    for j in 0..D {
                        p[i][j] = s[i][j] + (0..D).map(|m| h[i][m] * s[m][j]).sum::<f64>();
                    }
                }
            }
            Law::NeoHooke { lambda, mu } => {
                // P = μ (F − F⁻ᵀ) + λ ln J F⁻ᵀ, with F − F⁻ᵀ = F⁻ᵀ (FᵀF − I) = 2 F⁻ᵀ E.
                let fi = inverse(&plus_identity(h));
                let e = green_lagrange(h);
                let lnj = ln_det(h);
                for i in 0..D {
                    for j in 0..D {
                        // F^{-T}_iJ = F^{-1}_Ji
                        let fe: f64 = (0..D).map(|m| fi[m][i] * e[m][j]).sum();
                        p[i][j] = 2.0 * mu * fe + lambda * lnj * fi[j][i];
                    }
                }
            }
        }
        p
    }

    /// Tangent A = ∂P/∂F.
    pub fn tangent<const D: usize>(&self, h: &Mat<D>) -> Tangent<D> {
        let mut a = [[[[0.0; D]; D]; D]; D];
        let f = &plus_identity(h);
        match *self {
            Law::StVenantKirchhoff { lambda, mu } => {
                let s = self.pk2_svk(h);
                let mut ff = [[0.0; D]; D]; // F Fᵀ
                for i in 0..D {
                    for k in 0..D {
                        ff[i][k] = (0..D).map(|m| f[i][m] * f[k][m]).sum();
                    }
                }
                for i in 0..D {
                    for jj in 0..D {
                        for k in 0..D {
                            for l in 0..D {
                                let mut v = lambda * f[i][jj] * f[k][l] + mu * f[i][l] * f[k][jj];
                                if i == k {
                                    v += s[l][jj];
                                }
                                if jj == l {
                                    v += mu * ff[i][k];
                                }
                                a[i][jj][k][l] = v;
                            }
                        }
                    }
                }
            }
            Law::NeoHooke { lambda, mu } => {
                let fi = inverse(f);
                let lnj = ln_det(h);
                for i in 0..D {
                    for jj in 0..D {
                        for k in 0..D {
                            for l in 0..D {
                                let mut v = (mu - lambda * lnj) * fi[jj][k] * fi[l][i] + lambda * fi[jj][i] * fi[l][k];
                                if i == k && jj == l {
                                    v += mu;
                                }
                                a[i][jj][k][l] = v;
                            }
                        }
                    }
                }
            }
        }
        a
    }

    fn pk2_svk<const D: usize>(&self, h: &Mat<D>) -> Mat<D> {
        let Law::StVenantKirchhoff { lambda, mu } = *self else {
            unreachable!()
        };
        let e = green_lagrange(h);
        let tr: f64 = (0..D).map(|i| e[i][i]).sum();
        let mut s = [[0.0; D]; D];
        for i in 0..D {
            for j in 0..D {
                s[i][j] = 2.0 * mu * e[i][j] + if i == j { lambda * tr } else { 0.0 };
            }
        }
        s
    }
}

/// E = ½(H + Hᵀ + HᵀH) = ½(FᵀF − I).
pub fn green_lagrange<const D: usize>(h: &Mat<D>) -> Mat<D> {
    let mut e = [[0.0; D]; D];
    for i in 0..D {
        for j in 0..D {
            let hh: f64 = (0..D).map(|k| h[k][i] * h[k][j]).sum();
            e[i][j] = 0.5 * (h[i][j] + h[j][i] + hh);
        }
    }
    e
}

/// F = I + H.
pub fn plus_identity<const D: usize>(h: &Mat<D>) -> Mat<D> {
    let mut f = *h;
    for (i, row) in f.iter_mut().enumerate() {
        row[i] += 1.0;
    }
    f
}

/// det(I + H) − 1 from H: the sums of its principal minors, without the
/// cancellation of det(F) − 1.
pub fn det_minus_one<const D: usize>(h: &Mat<D>) -> f64 {
    let minor = |i: usize, j: usize| h[i][i] * h[j][j] - h[i][j] * h[j][i];
    if D == 2 {
        h[0][0] + h[1][1] + minor(0, 1)
    } else {
        let det3 = h[0][0] * minor(1, 2) - h[0][1] * (h[1][0] * h[2][2] - h[1][2] * h[2][0])
            + h[0][2] * (h[1][0] * h[2][1] - h[1][1] * h[2][0]);
        h[0][0] + h[1][1] + h[2][2] + minor(0, 1) + minor(0, 2) + minor(1, 2) + det3
    }
}

/// ln det(I + H) (non-finite for det ≤ 0).
fn ln_det<const D: usize>(h: &Mat<D>) -> f64 {
    let d = det_minus_one(h);
    if d > -1.0 {
        d.ln_1p()
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample<const D: usize>() -> Mat<D> {
        // A finite, non-symmetric deformation with J > 0.
        let vals = [[1.21, 0.17, -0.08], [-0.11, 0.93, 0.14], [0.05, -0.19, 1.07]];
        let mut f = [[0.0; D]; D];
        for i in 0..D {
            for j in 0..D {
                f[i][j] = vals[i][j];
            }
        }
        f
    }

    fn laws() -> [Law; 2] {
        let (lambda, mu) = lame(1.4e6, 0.4);
        [Law::StVenantKirchhoff { lambda, mu }, Law::NeoHooke { lambda, mu }]
    }

    /// H = F − I of a sample deformation.
    fn sample_h<const D: usize>() -> Mat<D> {
        let mut h = sample::<D>();
        for (i, row) in h.iter_mut().enumerate() {
            row[i] -= 1.0;
        }
        h
    }

    fn check<const D: usize>() {
        let f0 = sample_h::<D>();
        for law in laws() {
            let p = law.stress(&f0);
            let a = law.tangent(&f0);
            let h = 1e-6;
            let mut scale_p = 0.0f64;
            let mut scale_a = 0.0f64;
            for i in 0..D {
                for j in 0..D {
                    scale_p = scale_p.max(p[i][j].abs());
                    for k in 0..D {
                        for l in 0..D {
                            scale_a = scale_a.max(a[i][j][k][l].abs());
                        }
                    }
                }
            }
            for k in 0..D {
                for l in 0..D {
                    let (mut fp, mut fm) = (f0, f0);
                    fp[k][l] += h;
                    fm[k][l] -= h;
                    // P = ∂W/∂F
                    let dw = (law.energy(&fp) - law.energy(&fm)) / (2.0 * h);
                    assert!(
                        (dw - p[k][l]).abs() <= 1e-6 * scale_p,
                        "{law:?} D={D} P[{k}][{l}]: {} vs {dw}",
                        p[k][l]
                    );
                    // A = ∂P/∂F
                    let (pp, pm) = (law.stress(&fp), law.stress(&fm));
                    for i in 0..D {
                        for j in 0..D {
                            let fd = (pp[i][j] - pm[i][j]) / (2.0 * h);
                            assert!(
                                (fd - a[i][j][k][l]).abs() <= 1e-6 * scale_a,
                                "{law:?} D={D} A[{i}][{j}][{k}][{l}]: {} vs {fd}",
                                a[i][j][k][l]
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn stress_and_tangent_match_finite_differences_2d() {
        check::<2>();
    }

    #[test]
    fn stress_and_tangent_match_finite_differences_3d() {
        check::<3>();
    }

    #[test]
    fn small_strains_keep_their_digits() {
        // A strain of 1e-7: formed from F = I + H it keeps about 9 digits,
        // formed from H all 16.
        let (lambda, mu) = lame(1.0e6, 0.3);
        let h = [[1e-7, 2e-8], [-3e-8, 5e-8]];
        for law in [Law::StVenantKirchhoff { lambda, mu }, Law::NeoHooke { lambda, mu }] {
            let p = law.stress(&h);
            // Linear elasticity plus the quadratic terms (relative 1e-7).
            let tr = h[0][0] + h[1][1];
            let lin = |i: usize, j: usize| mu * (h[i][j] + h[j][i]) + if i == j { lambda * tr } else { 0.0 };
            for i in 0..2 {
                for j in 0..2 {
                    let rel = (p[i][j] - lin(i, j)).abs() / lin(0, 0).abs();
                    assert!(rel < 1e-6, "{law:?} P[{i}][{j}] = {} vs {}", p[i][j], lin(i, j));
                }
            }
            assert!((det_minus_one(&h) - (1.5e-7 + 1e-7 * 5e-8 + 6e-16)).abs() < 1e-22);
        }
    }

    #[test]
    fn stress_free_reference_and_small_strain_limit() {
        let (lambda, mu) = lame(1.0e3, 0.3);
        for law in [Law::StVenantKirchhoff { lambda, mu }, Law::NeoHooke { lambda, mu }] {
            let id = [[0.0; 3]; 3]; // H = 0: F = I
            let p = law.stress(&id);
            assert!(p.iter().flatten().all(|v| v.abs() < 1e-12), "{law:?}");
            // Linear elasticity at F = I: A_iJkL = λ δ_iJ δ_kL + μ (δ_ik δ_JL + δ_iL δ_Jk).
            let a = law.tangent(&id);
            let d = |x: usize, y: usize| if x == y { 1.0 } else { 0.0 };
            for i in 0..3 {
                for j in 0..3 {
                    for k in 0..3 {
                        for l in 0..3 {
                            let lin = lambda * d(i, j) * d(k, l) + mu * (d(i, k) * d(j, l) + d(i, l) * d(j, k));
                            assert!((a[i][j][k][l] - lin).abs() < 1e-9 * (lambda + mu), "{law:?}");
                        }
                    }
                }
            }
        }
    }
}
