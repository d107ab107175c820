//! Element residual of stabilised Q1/Q1 ALE Navier–Stokes, written once over
//! [`Scalar`]: with `f64` it is the residual, with `Dual` the residual and
//! its exact Jacobian (Newton with every term linearised, including the
//! velocity-dependent stabilisation parameters).
//!
//! Unknowns per node `a`: velocity `up[a*(D+1)+i]`, pressure `up[a*(D+1)+D]`.
//! One-step-θ on the configuration of the step (x^{n+θ}); the pressure and
//! the continuity equation are implicit (level n+1), and the continuity
//! equation and LSIC's ∇·u are taken on the configuration of level n+1,
//! x^{n+1} = x^{n+θ} + (1−θ)Δt u_G, where u^{n+1} lives. (On x^{n+θ}, ∇·u^{n+1}
//! is off by O(Δt |∇u_G|), which makes the scheme first order in time on a
//! moving mesh; the momentum terms' shifts cancel between the θ levels.
//! PSPG's residual is still of level n+θ, which leaves a first-order term
//! of size O(τ_M Δt): docs/fluid.md, "Order in time".)
//!
//! ```text
//! r_w = ∫ ρ(u−uⁿ)/Δt·w + θ a(u;w) + (1−θ) a(uⁿ;w) − ∫ p ∇·w          (Galerkin)
//!     + ∫ τ_M ρ (c·∇w)·R_M + ∫ τ_C (∇·u)(∇·w)                         (SUPG, LSIC)
//! r_q = ∫ q ∇·u + ∫ τ_M ∇q·R_M                                          (PSPG)
//! a(u;w) = ∫ ρ(c·∇)u·w + μ-term − f·w,   c = u − u_G
//! R_M = ρ(u−uⁿ)/Δt + θ(ρ(c·∇)u − f) + (1−θ)(ρ(cⁿ·∇)uⁿ − fⁿ) + ∇p
//! ```
//!
//! The viscous part of the strong residual R_M is left out (it needs second
//! derivatives, which bilinear elements do not represent); the resulting
//! inconsistency is O(h²) in the continuity equation.
//!
//! τ_M = [(2ρ|c|/h)² + (12μ/h²)²]^(−1/2) (Shakib–Tezduyar with C_I = 12
//! for bilinears, without the time-step term, so that the stabilisation and
//! its O(h²) inconsistency do not depend on Δt), τ_C = ρ(h/2)|c| min(1, Re_h/3) with
//! Re_h = ρ|c|h/(2μ) (Tezduyar's LSIC), h = cell volume^(1/D).

use crate::fem::dual::Scalar;
use crate::fem::element::invert;
use crate::fem::Q1;

/// Most quadrature points a cell has here (2 per direction in 3D).
pub const MAX_POINTS: usize = 8;

#[derive(Debug, Clone, Copy)]
pub struct Coefficients {
    pub density: f64,
    pub viscosity: f64,
    /// `None`: steady (no time derivative, θ = 1).
    pub dt: Option<f64>,
    pub theta: f64,
    /// μ∇u:∇w instead of 2μ ε(u):ε(w).
    pub laplacian: bool,
    /// The mesh moves (or may: FSI), so the configuration of level n+1
    /// differs from the step's; on a fixed mesh the continuity equation
    /// reuses the step's mapping.
    pub mesh_moves: bool,
}

/// Known data of one cell. Coordinates and grid velocity have the number
/// type of the unknowns, so that a monolithic FSI Jacobian can differentiate
/// through the mesh motion (the fluid-only solver passes constants).
pub struct CellData<'a, T, const D: usize> {
    /// Node coordinates of the step's configuration (N × D).
    pub x: &'a [T],
    /// Grid velocity (N × D).
    pub grid_velocity: &'a [T],
    /// Old velocity and pressure (N × (D+1)).
    pub old: &'a [f64],
    /// Body force per volume at each quadrature point, new and old level.
    pub force_new: &'a [[f64; D]],
    pub force_old: &'a [[f64; D]],
}

/// The unknowns and known data interpolated at one quadrature point.
struct Point<T, const D: usize> {
    u: [T; D],
    /// ∂u/∂ξ (reference gradient).
    ru: [[T; D]; D],
    gu: [[T; D]; D],
    p: T,
    gp: [T; D],
    uo: [f64; D],
    guo: [[T; D]; D],
    ug: [T; D],
}

/// The unknowns and known data at quadrature point `q`, from the shape
/// values, the reference gradients and the mapping's inverse `inv`
/// (∂ξ_k/∂x_j = inv[k][j]). Gradients are taken in reference coordinates
/// and mapped once per point: with dual numbers that is D³ products of
/// two duals instead of N·D² (the shape gradients themselves are never
/// formed).
#[inline(always)]
fn interpolate<T: Scalar, const D: usize, const N: usize>(
    (shape, rg): (&[f64; N], &[[f64; D]; N]),
    inv: &[[T; D]; D],
    cell: &CellData<T, D>,
    up: &[T],
) -> Point<T, D> {
    let nv = D + 1;
    let zero = T::from_f64(0.0);
    let mut pt = Point {
        u: [zero; D],
        ru: [[zero; D]; D],
        gu: [[zero; D]; D],
        p: zero,
        gp: [zero; D],
        uo: [0.0; D],
        guo: [[zero; D]; D],
        ug: [zero; D],
    };
    // Reference gradients ∂(·)/∂ξ_k.
    let mut ru = [[zero; D]; D];
    let mut ruo = [[0.0; D]; D];
    let mut rp = [zero; D];
    for a in 0..N {
        let na = shape[a];
        for i in 0..D {
            let ua = up[a * nv + i];
            let uoa = cell.old[a * nv + i];
            pt.u[i] += ua * na;
            pt.uo[i] += uoa * na;
            pt.ug[i] += cell.grid_velocity[a * D + i] * na;
            for k in 0..D {
                ru[i][k] += ua * rg[a][k];
                ruo[i][k] += uoa * rg[a][k];
            }
        }
        let pa = up[a * nv + D];
        pt.p += pa * na;
        for k in 0..D {
            rp[k] += pa * rg[a][k];
        }
    }
    for j in 0..D {
        for k in 0..D {
            let ikj = inv[k][j];
            for i in 0..D {
                pt.gu[i][j] += ru[i][k] * ikj;
                pt.guo[i][j] += ikj * ruo[i][k];
            }
            pt.gp[j] += rp[k] * ikj;
        }
    }
    pt.ru = ru;
    pt
}

/// ∇·u at quadrature point `q` on the configuration of level n+1, reached
/// from the step's configuration by moving the nodes `shift` u_G
/// (shift = (1−θ)Δt), and that configuration's weight det J · w_q.
#[inline(always)]
fn divergence_at_step_end<T: Scalar, const D: usize, const N: usize>(
    e: &Q1<D, N>,
    q: usize,
    cell: &CellData<T, D>,
    ru: &[[T; D]; D],
    shift: f64,
) -> (T, T) {
    let rg = &e.ref_grads[q];
    let mut jac = [[T::from_f64(0.0); D]; D];
    for a in 0..N {
        for i in 0..D {
            let xa = cell.x[a * D + i] + cell.grid_velocity[a * D + i] * shift;
            for j in 0..D {
                jac[i][j] += xa * rg[a][j];
            }
        }
    }
    let (det, inv) = invert(&jac);
    let mut div = T::from_f64(0.0);
    for i in 0..D {
        for k in 0..D {
            div += ru[i][k] * inv[k][i];
        }
    }
    (div, det * e.rule.weights[q])
}

/// The cell's size and the constant parts of τ_M.
#[derive(Clone, Copy)]
struct CellScale<T> {
    h: T,
    h2: T,
    tau_const: T,
    tau_conv: T,
}

/// τ_M and τ_C for |c|² = `cc`.
#[inline(always)]
fn stabilisation<T: Scalar>(cc: T, s: CellScale<T>, rho: f64, mu: f64) -> (T, T) {
    let tau_m = T::from_f64(1.0) / (cc * s.tau_conv + s.tau_const).sqrt();
    let re_h = cc.value().sqrt() * rho * s.h.value() / (2.0 * mu);
    let tau_c = if re_h < 3.0 {
        cc * s.h2 * (rho * rho / (12.0 * mu))
    } else {
        cc.sqrt() * s.h * (rho / 2.0)
    };
    (tau_m, tau_c)
}

/// Viscous flux μ(∇u + ∇uᵀ) (or μ∇u), θ-weighted.
#[inline(always)]
fn viscous_flux<T: Scalar, const D: usize>(pt: &Point<T, D>, mu: f64, theta: f64, laplacian: bool) -> [[T; D]; D] {
    let mut flux = [[T::from_f64(0.0); D]; D];
    for i in 0..D {
        for j in 0..D {
            let mut f = pt.gu[i][j] * (theta * mu) + pt.guo[i][j] * ((1.0 - theta) * mu);
            if !laplacian {
                f += pt.gu[j][i] * (theta * mu) + pt.guo[j][i] * ((1.0 - theta) * mu);
            }
            flux[i][j] = f;
        }
    }
    flux
}

/// The cell's volume, and at each quadrature point the weight det J · w_q
/// and the inverse of the mapping's Jacobian J = ∂x/∂ξ.
#[inline(always)]
fn mapping<T: Scalar, const D: usize, const N: usize>(
    e: &Q1<D, N>,
    x: &[T],
    inverses: &mut [[[T; D]; D]; N],
    weights: &mut [T; N],
) -> T {
    let mut volume = T::from_f64(0.0);
    for q in 0..e.rule.len() {
        let rg = &e.ref_grads[q];
        let mut jac = [[T::from_f64(0.0); D]; D];
        for a in 0..N {
            for i in 0..D {
                for j in 0..D {
                    jac[i][j] += x[a * D + i] * rg[a][j];
                }
            }
        }
        let (det, inv) = invert(&jac);
        inverses[q] = inv;
        weights[q] = det * e.rule.weights[q];
        volume += weights[q];
    }
    volume
}

/// Residual `r` (N × (D+1)) of the cell for the unknowns `up`.
pub fn cell_residual<T: Scalar, const D: usize, const N: usize>(
    e: &Q1<D, N>,
    cell: &CellData<T, D>,
    k: &Coefficients,
    up: &[T],
    r: &mut [T],
) {
    let nv = D + 1;
    let zero = T::from_f64(0.0);
    r[..N * nv].fill(zero);
    // The 2^D-point Gauss rule has as many points as the cell has nodes;
    // buffers of that size (not MAX_POINTS) keep the zeroing of the dual
    // numbers' derivative arrays to what is used.
    assert!(e.rule.len() <= N, "the fluid kernel uses the 2-point Gauss rule");
    let mut inverses = [[[zero; D]; D]; N];
    let mut weights = [zero; N];
    let volume = mapping(e, cell.x, &mut inverses, &mut weights);
    // Callers reject inverted cells; the sign guard only keeps h finite.
    let h = if volume.value() > 0.0 { volume } else { -volume }.powf(1.0 / D as f64);
    let h2 = h * h;
    let (rho, mu) = (k.density, k.viscosity);
    let (theta, inv_dt) = match k.dt {
        Some(dt) => (k.theta, 1.0 / dt),
        None => (1.0, 0.0),
    };
    // With θ = 1 (or steady, or a fixed mesh) the step's configuration is
    // that of level n+1.
    let end_shift =
        k.dt.filter(|_| theta != 1.0 && k.mesh_moves)
            .map(|dt| (1.0 - theta) * dt);
    // No 2ρ/Δt term: with it τ → Δt/2ρ for small steps, and the dropped
    // viscous part of R_M would leave an O(Δt) inconsistency as h → 0.
    let viscous = T::from_f64(12.0 * mu) / h2;
    let scale = CellScale {
        h,
        h2,
        tau_const: viscous * viscous,
        tau_conv: T::from_f64(4.0 * rho * rho) / h2,
    };
    for q in 0..e.rule.len() {
        let (inv, w) = (&inverses[q], weights[q]);
        let (shape, rg) = (&e.values[q], &e.ref_grads[q]);
        let pt = interpolate((shape, rg), inv, cell, up);
        let mut c = [zero; D];
        let mut cc = zero;
        for j in 0..D {
            c[j] = pt.u[j] - pt.ug[j];
            cc += c[j] * c[j];
        }
        let (div, div_weight) = match end_shift {
            Some(shift) => divergence_at_step_end(e, q, cell, &pt.ru, shift),
            None => {
                let mut div = zero;
                for i in 0..D {
                    div += pt.gu[i][i];
                }
                (div, w)
            }
        };
        // Time derivative plus θ-weighted convection and force: the Galerkin
        // "mass" part, which is also the strong residual without ∇p.
        let mut inertia = [zero; D];
        let mut strong = [zero; D];
        for i in 0..D {
            let mut conv = zero;
            let mut conv_old = zero;
            for j in 0..D {
                conv += c[j] * pt.gu[i][j];
                conv_old += (-pt.ug[j] + pt.uo[j]) * pt.guo[i][j];
            }
            let known = (conv_old * rho - cell.force_old[q][i]) * (1.0 - theta) - theta * cell.force_new[q][i];
            inertia[i] = (pt.u[i] - pt.uo[i]) * (rho * inv_dt) + conv * (theta * rho) + known;
            strong[i] = inertia[i] + pt.gp[i];
        }
        let (tau_m, tau_c) = stabilisation(cc, scale, rho, mu);
        let supg = tau_m * rho;
        // Row i of the momentum equation is Σ_q w [inertia_i N_a + G_ij ∂N_a/∂x_j]
        // (Galerkin, SUPG, LSIC and the pressure); the continuity row is
        // Σ_q w [div N_a + τ_M R_M,j ∂N_a/∂x_j] (PSPG).
        let flux = viscous_flux(&pt, mu, theta, k.laplacian);
        // LSIC (grad-div) and the pressure act on ∂w_i/∂x_i.
        let graddiv = tau_c * div;
        let mut g = [[zero; D]; 4];
        for i in 0..D {
            let tau_strong = strong[i] * supg;
            for j in 0..D {
                g[i][j] = flux[i][j] + c[j] * tau_strong;
            }
            g[i][i] += graddiv - pt.p;
            g[D][i] = tau_m * strong[i];
        }
        mass_and_gradient_terms::<T, D, N>((shape, rg), (inv, w), (&g, inertia, div * div_weight), r);
    }
}

/// Add to `r` one quadrature point's Σ_a [m_row N_a + g_row,j ∂N_a/∂x_j]
/// for the rows' mass coefficients `m` (inertia weighted by `w`, then the
/// continuity's ∇·u already weighted) and gradient coefficients `g`,
/// weighted by `w`. As ∂N_a/∂x_j = Σ_k ∂N_a/∂ξ_k inv[k][j],
/// the coefficients are mapped to reference gradients once; the node loop
/// is then sums of coefficients times constants.
#[inline(always)]
fn mass_and_gradient_terms<T: Scalar, const D: usize, const N: usize>(
    (shape, rg): (&[f64; N], &[[f64; D]; N]),
    (inv, w): (&[[T; D]; D], T),
    (g, inertia, weighted_div): (&[[T; D]; 4], [T; D], T),
    r: &mut [T],
) {
    let nv = D + 1;
    let zero = T::from_f64(0.0);
    let mut winv = [[zero; D]; D];
    for kk in 0..D {
        for j in 0..D {
            winv[kk][j] = w * inv[kk][j];
        }
    }
    let mut reference = [[zero; D]; 4];
    for (row, gr) in reference.iter_mut().zip(g).take(nv) {
        for kk in 0..D {
            let mut s = zero;
            for j in 0..D {
                s += winv[kk][j] * gr[j];
            }
            row[kk] = s;
        }
    }
    let mut mass = [zero; 4];
    for i in 0..D {
        mass[i] = inertia[i] * w;
    }
    mass[D] = weighted_div;
    for a in 0..N {
        let na = shape[a];
        for row in 0..nv {
            let mut v = mass[row] * na;
            for kk in 0..D {
                v += reference[row][kk] * rg[a][kk];
            }
            r[a * nv + row] += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::dual::Dual;

    /// The AD derivatives match central differences of the f64 residual on
    /// a distorted, moving cell with flow in every term: with respect to the
    /// unknowns, the node coordinates and the grid velocity (what the
    /// monolithic FSI Jacobian needs). `M` = N (D+1) + 2 N D.
    fn check<const D: usize, const N: usize, const M: usize>() {
        let e = Q1::<D, N>::new(2);
        let nv = D + 1;
        let (nu, nx) = (N * nv, N * D);
        assert_eq!(M, nu + 2 * nx);
        // z = [unknowns, coordinates, grid velocity]
        let mut z = vec![0.0; M];
        let mut old = vec![0.0; nu];
        for a in 0..N {
            for i in 0..D {
                let corner = ((a >> i) & 1) as f64;
                z[nu + a * D + i] = 0.1 * corner + 0.013 * ((a * 7 + i * 3) % 5) as f64;
                z[nu + nx + a * D + i] = 0.05 * ((a + 2 * i) % 3) as f64;
            }
            for i in 0..nv {
                old[a * nv + i] = 0.3 + 0.1 * ((3 * a + i) % 4) as f64;
                z[a * nv + i] = 0.5 + 0.2 * ((5 * a + 2 * i) % 7) as f64;
            }
        }
        let force = vec![[0.7; D]; MAX_POINTS];
        // The cell of z = [unknowns, coordinates, grid velocity], in f64 or dual numbers.
        fn cell_of<'a, T, const D: usize>(
            z: &'a [T],
            (nu, nx): (usize, usize),
            old: &'a [f64],
            force: &'a [[f64; D]],
        ) -> CellData<'a, T, D> {
            CellData {
                x: &z[nu..nu + nx],
                grid_velocity: &z[nu + nx..],
                old,
                force_new: force,
                force_old: force,
            }
        }
        let residual = |z: &[f64], k: &Coefficients, r: &mut [f64]| {
            cell_residual(&e, &cell_of(z, (nu, nx), &old, &force), k, &z[..nu], r);
        };
        for (dt, laplacian, mu) in [(Some(0.01), false, 1e-3), (None, true, 1e-2), (Some(1.0), false, 1.0)] {
            let k = Coefficients {
                density: 1.2,
                viscosity: mu,
                dt,
                theta: 0.66,
                laplacian,
                mesh_moves: true,
            };
            let zd: Vec<Dual<M>> = z.iter().enumerate().map(|(j, &v)| Dual::variable(v, j)).collect();
            let cell = cell_of(&zd, (nu, nx), &old, &force);
            let mut rd = vec![Dual::<M>::from_f64(0.0); nu];
            cell_residual(&e, &cell, &k, &zd[..nu], &mut rd);
            let (mut rp, mut rm, mut r0) = (vec![0.0; nu], vec![0.0; nu], vec![0.0; nu]);
            residual(&z, &k, &mut r0);
            let scale = rd.iter().flat_map(|v| v.d.iter()).fold(0.0f64, |m, v| m.max(v.abs()));
            for j in 0..M {
                let hstep = 1e-6;
                let mut a = z.clone();
                a[j] += hstep;
                residual(&a, &k, &mut rp);
                a[j] -= 2.0 * hstep;
                residual(&a, &k, &mut rm);
                for i in 0..nu {
                    assert!((rd[i].v - r0[i]).abs() < 1e-14 * (1.0 + r0[i].abs()));
                    let fd = (rp[i] - rm[i]) / (2.0 * hstep);
                    assert!(
                        (fd - rd[i].d[j]).abs() < 1e-6 * scale,
                        "dr[{i}]/dz[{j}]: AD {} vs FD {fd}",
                        rd[i].d[j]
                    );
                }
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences_2d() {
        check::<2, 4, 28>();
    }

    #[test]
    fn jacobian_matches_finite_differences_3d() {
        check::<3, 8, 80>();
    }

    /// A uniform flow with constant pressure has zero residual on any
    /// moving mesh (the discrete form of geometric conservation).
    #[test]
    fn uniform_flow_has_zero_residual_on_a_moving_cell() {
        let e = Q1::<2, 4>::new(2);
        let x = [0.0, 0.0, 1.1, 0.1, 1.2, 1.3, -0.1, 0.9];
        let ug = [0.3, -0.2, 0.1, 0.5, -0.4, 0.2, 0.0, 0.7];
        let mut up = [0.0; 12];
        for a in 0..4 {
            up[a * 3] = 1.5;
            up[a * 3 + 1] = -0.5;
            up[a * 3 + 2] = 2.0;
        }
        let force = [[0.0; 2]; MAX_POINTS];
        let cell = CellData {
            x: &x,
            grid_velocity: &ug,
            old: &up,
            force_new: &force,
            force_old: &force,
        };
        let k = Coefficients {
            density: 1.0,
            viscosity: 1e-3,
            dt: Some(0.1),
            theta: 0.5,
            laplacian: false,
            mesh_moves: true,
        };
        let mut r = [0.0; 12];
        cell_residual(&e, &cell, &k, &up, &mut r);
        // Only the pressure term −∫p∇·w survives; it sums to zero over the cell.
        for i in 0..2 {
            let s: f64 = (0..4).map(|a| r[a * 3 + i]).sum();
            assert!(s.abs() < 1e-14, "{s}");
        }
        for a in 0..4 {
            assert!(r[a * 3 + 2].abs() < 1e-14);
        }
    }
}
