//! Element residual and tangent of total-Lagrangian hyperelasticity.

use crate::fem::Q1;
use crate::physics::materials::Law;

/// `r[a*D+i] = ∫ P_iJ ∂N_a/∂X_J − ∫ ρ b_i N_a` and, if asked,
/// `k[(a*D+i)*(N*D) + b*D+k] = ∫ ∂N_a/∂X_J A_iJkL ∂N_b/∂X_L`, for
/// reference coordinates `x` and nodal displacements `u` (N × D).
/// Returns the smallest det F (≤ 0: the element inverted).
#[allow(clippy::too_many_arguments)]
pub fn cell<const D: usize, const N: usize>(
    e: &Q1<D, N>,
    x: &[f64],
    u: &[f64],
    law: &Law,
    rho_b: &[f64; D],
    r: &mut [f64],
    mut k: Option<&mut [f64]>,
) -> f64 {
    let nd = N * D;
    r[..nd].fill(0.0);
    if let Some(k) = k.as_deref_mut() {
        k[..nd * nd].fill(0.0);
    }
    let mut g = [[0.0; D]; N];
    let mut min_j = f64::INFINITY;
    for q in 0..e.rule.len() {
        let det = e.gradients(q, x, &mut g);
        let w = det * e.rule.weights[q];
        // The displacement gradient H = F − I (the law forms the strain from it).
        let mut f = [[0.0; D]; D];
        for a in 0..N {
            for i in 0..D {
                for jj in 0..D {
                    f[i][jj] += u[a * D + i] * g[a][jj];
                }
            }
        }
        min_j = min_j.min(1.0 + crate::physics::materials::det_minus_one(&f));
        let p = law.stress(&f);
        for a in 0..N {
            for i in 0..D {
                let mut v = -rho_b[i] * e.values[q][a];
                for jj in 0..D {
                    v += p[i][jj] * g[a][jj];
                }
                r[a * D + i] += w * v;
            }
        }
        if let Some(k) = k.as_deref_mut() {
            let t = law.tangent(&f);
            for a in 0..N {
                for i in 0..D {
                    let row = (a * D + i) * nd;
                    for b in 0..N {
                        for kk in 0..D {
                            let mut v = 0.0;
                            for jj in 0..D {
                                for l in 0..D {
                                    v += g[a][jj] * t[i][jj][kk][l] * g[b][l];
                                }
                            }
                            k[row + b * D + kk] += w * v;
                        }
                    }
                }
            }
        }
    }
    min_j
}

/// Strain energy ∫ W(F) of a cell with reference coordinates `x` and
/// nodal displacements `u`.
pub fn cell_energy<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64], u: &[f64], law: &Law) -> f64 {
    let mut g = [[0.0; D]; N];
    let mut total = 0.0;
    for q in 0..e.rule.len() {
        let det = e.gradients(q, x, &mut g);
        // H = F − I.
        let mut f = [[0.0; D]; D];
        for a in 0..N {
            for i in 0..D {
                for jj in 0..D {
                    f[i][jj] += u[a * D + i] * g[a][jj];
                }
            }
        }
        total += det * e.rule.weights[q] * law.energy(&f);
    }
    total
}

/// Element consistent mass ∫ ρ N_a N_b δ_ik (N·D × N·D, node-major).
pub fn consistent_mass<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64], rho: f64) -> Vec<f64> {
    let mut me = vec![0.0; N * D * N * D];
    consistent_mass_into(e, x, rho, &mut me);
    me
}

/// The scalar consistent mass ∫ ρ N_a N_b (N × N) into `me`: the vector
/// field's mass is M_ab δ_ij.
pub fn scalar_mass_into<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64], rho: f64, me: &mut [f64]) {
    me[..N * N].fill(0.0);
    let mut g = [[0.0; D]; N];
    for q in 0..e.rule.len() {
        let w = e.gradients(q, x, &mut g) * e.rule.weights[q] * rho;
        for a in 0..N {
            for b in 0..N {
                me[a * N + b] += w * e.values[q][a] * e.values[q][b];
            }
        }
    }
}

/// [`consistent_mass`] into `me` (N·D × N·D), without allocating: the
/// scalar mass on the diagonal of each D × D block.
pub fn consistent_mass_into<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64], rho: f64, me: &mut [f64]) {
    let nd = N * D;
    let mut scalar = [0.0; 64]; // N ≤ 8 (Q1 in 3D)
    scalar_mass_into::<D, N>(e, x, rho, &mut scalar);
    me[..nd * nd].fill(0.0);
    for a in 0..N {
        for b in 0..N {
            for i in 0..D {
                me[(a * D + i) * nd + b * D + i] = scalar[a * N + b];
            }
        }
    }
}
