//! The coefficients of one region and its element kernels: no PETSc, no
//! mesh, only numbers (pointwise physics, element residual and Jacobian,
//! SUPG where the convective velocity is non-zero).

use crate::expr::Expr;
use crate::fem::{FaceQ1, Q1};
use crate::physics::kinetics::Kinetics;

/// How a region treats the time derivative and transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Form {
    /// ALE convection–diffusion: convective velocity c = u − u_G.
    Convective,
    /// Material form with the dilatation term Φ ∇·u_G (no convection).
    Conservative,
}

/// Coefficients of one region.
#[derive(Debug, Clone)]
pub struct RegionModel {
    pub diffusivity: f64,
    pub kinetics: Kinetics,
    pub form: Form,
    pub source: Expr,
}

/// Element data of one cell at one time level.
pub struct CellState<'a, const D: usize, const N: usize> {
    /// Node coordinates (N × D).
    pub x: &'a [f64],
    /// Φ at the nodes.
    pub phi: &'a [f64; N],
    /// Fluid velocity u and grid velocity u_G at the nodes.
    pub u: &'a [[f64; D]; N],
    pub ug: &'a [[f64; D]; N],
}

/// Stabilisation parameter (Shakib) for convective velocity |c|, cell
/// size h, diffusivity D and time step (None: steady).
#[inline]
pub fn tau_supg(c_norm: f64, h: f64, d: f64, dt: Option<f64>) -> f64 {
    let mut inv2 = (2.0 * c_norm / h).powi(2) + 9.0 * (4.0 * d / (h * h)).powi(2);
    if let Some(dt) = dt {
        inv2 += (2.0 / dt).powi(2);
    }
    if inv2 > 0.0 {
        1.0 / inv2.sqrt()
    } else {
        0.0
    }
}

/// Cell size along the velocity (for τ): the cell's volume^(1/D).
#[inline]
pub fn cell_size<const D: usize>(volume: f64) -> f64 {
    volume.powf(1.0 / D as f64)
}

/// What the implicit cell kernel adds beyond the residual.
#[derive(Default, Clone, Copy)]
pub struct CellIntegrals {
    /// ∫ R(Φ), ∫ f, ∫ c·∇Φ, ∫ Φ ∇·u_G over the cell (at the new level).
    pub reaction: f64,
    pub source: f64,
    pub convection: f64,
    pub dilatation: f64,
}

/// The θ-scheme's weights of one implicit cell evaluation.
#[derive(Clone, Copy)]
struct Weights {
    theta: f64,
    /// θ of the reaction (1 for zero-order kinetics).
    theta_r: f64,
    inv_dt: f64,
    /// 1 for the conservative form's dilatation term, else 0.
    beta: f64,
}

/// The fields at one quadrature point of the new level (and the old Φ).
struct Point<const D: usize> {
    phi: f64,
    phio: f64,
    gphi: [f64; D],
    gphio: [f64; D],
    /// Convective velocity c = u − u_G and ∇·u_G.
    c: [f64; D],
    div_ug: f64,
}

/// Which terms a cell has, so that absent ones cost nothing.
struct Terms {
    /// Φ is needed (residual, or nonlinear kinetics in the Jacobian).
    need_phi: bool,
    residual: bool,
    /// c ≠ 0 somewhere in the cell.
    flows: bool,
    /// u_G ≠ 0 in a conservative region (dilatation).
    dilates: bool,
}

impl<const D: usize> Point<D> {
    #[inline(always)]
    fn at<const N: usize>(
        nv: &[f64; N],
        g: &[[f64; D]; N],
        new: &CellState<D, N>,
        phi_old: &[f64; N],
        terms: &Terms,
    ) -> Self {
        let mut p = Point::<D> {
            phi: 0.0,
            phio: 0.0,
            gphi: [0.0; D],
            gphio: [0.0; D],
            c: [0.0; D],
            div_ug: 0.0,
        };
        if terms.need_phi {
            for a in 0..N {
                p.phi += nv[a] * new.phi[a];
            }
        }
        if terms.residual {
            for a in 0..N {
                p.phio += nv[a] * phi_old[a];
                for i in 0..D {
                    p.gphi[i] += g[a][i] * new.phi[a];
                    p.gphio[i] += g[a][i] * phi_old[a];
                }
            }
        }
        if terms.flows {
            for a in 0..N {
                for i in 0..D {
                    p.c[i] += nv[a] * (new.u[a][i] - new.ug[a][i]);
                }
            }
        }
        if terms.dilates {
            for a in 0..N {
                for i in 0..D {
                    p.div_ug += g[a][i] * new.ug[a][i];
                }
            }
        }
        p
    }

    fn c_norm2(&self) -> f64 {
        let mut s = 0.0;
        for i in 0..D {
            s += self.c[i] * self.c[i];
        }
        s
    }
}

/// The kernel's per-point residual: adds to `r` and the balance `ints`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn point_residual<const D: usize, const N: usize>(
    r: &mut [f64; N],
    ints: &mut CellIntegrals,
    pt: &Point<D>,
    (nv, g, w): (&[f64; N], &[[f64; D]; N], f64),
    model: &RegionModel,
    wt: Weights,
    sources: (f64, &dyn Fn() -> f64),
    tau: f64,
) {
    let (theta, theta_r, inv_dt, beta) = (wt.theta, wt.theta_r, wt.inv_dt, wt.beta);
    let (phi, phio) = (pt.phi, pt.phio);
    let rate = model.kinetics.rate(phi);
    let f = sources.0;
    let (mut c_gphi, mut c_gphio) = (0.0, 0.0);
    for i in 0..D {
        c_gphi += pt.c[i] * pt.gphi[i];
        c_gphio += pt.c[i] * pt.gphio[i];
    }
    ints.reaction += theta_r * w * rate;
    ints.source += theta * w * f;
    ints.convection += theta * w * c_gphi;
    ints.dilatation += theta * w * beta * phi * pt.div_ug;
    let pointwise = c_gphi + beta * phi * pt.div_ug - f;
    let strong = if tau > 0.0 {
        let fo = (sources.1)();
        (phi - phio) * inv_dt
            + theta * (c_gphi - f)
            + theta_r * rate
            + (1.0 - theta) * (c_gphio - fo)
            + (1.0 - theta_r) * model.kinetics.rate(phio)
    } else {
        0.0
    };
    let dcoef = model.diffusivity;
    for a in 0..N {
        let mut dot = 0.0;
        let mut c_ga = 0.0;
        for i in 0..D {
            dot += pt.gphi[i] * g[a][i];
            c_ga += pt.c[i] * g[a][i];
        }
        r[a] += w
            * (nv[a] * (phi - phio) * inv_dt
                + theta * (dcoef * dot + nv[a] * pointwise)
                + theta_r * nv[a] * rate
                + tau * c_ga * strong);
    }
}

/// The kernel's per-point Jacobian: the symmetric part (time, diffusion,
/// reaction, dilatation) into the upper triangle of `j`, convection and
/// its streamline test functions into `conv`; whether `conv` got any.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn point_jacobian<const D: usize, const N: usize>(
    j: &mut [f64],
    conv: &mut [f64],
    pt: &Point<D>,
    (nv, g, w): (&[f64; N], &[[f64; D]; N], f64),
    model: &RegionModel,
    wt: Weights,
    tau: f64,
    c_norm2: f64,
) -> bool {
    let (theta, theta_r, inv_dt, beta) = (wt.theta, wt.theta_r, wt.inv_dt, wt.beta);
    let drate = model.kinetics.derivative(pt.phi);
    let wm = w * (inv_dt + theta_r * drate + theta * beta * pt.div_ug);
    let wd = w * theta * model.diffusivity;
    for a in 0..N {
        for b in a..N {
            let mut dot = 0.0;
            for i in 0..D {
                dot += g[a][i] * g[b][i];
            }
            j[a * N + b] += wd * dot;
        }
    }
    if wm != 0.0 {
        for a in 0..N {
            for b in a..N {
                j[a * N + b] += wm * nv[a] * nv[b];
            }
        }
    }
    if c_norm2 <= 0.0 {
        return false;
    }
    let c = &pt.c;
    for a in 0..N {
        let mut c_ga = 0.0;
        for i in 0..D {
            c_ga += c[i] * g[a][i];
        }
        for b in 0..N {
            let mut c_gb = 0.0;
            for i in 0..D {
                c_gb += c[i] * g[b][i];
            }
            let lin = nv[b] * inv_dt + theta * c_gb + theta_r * drate * nv[b];
            conv[a * N + b] += w * (theta * nv[a] * c_gb + tau * c_ga * lin);
        }
    }
    true
}

/// Which terms the cell has.
fn cell_terms<const D: usize, const N: usize>(new: &CellState<D, N>, model: &RegionModel, residual: bool) -> Terms {
    let convective = model.form == Form::Convective;
    let (mut moves, mut flows) = (false, false);
    for a in 0..N {
        for i in 0..D {
            moves |= new.ug[a][i] != 0.0;
            flows |= convective && new.u[a][i] != new.ug[a][i];
        }
    }
    Terms {
        need_phi: residual || !model.kinetics.is_linear(),
        residual,
        flows,
        dilates: moves && !convective,
    }
}

/// Implicit part of the θ-scheme on the new configuration: residual
/// `r` (N) and Jacobian `jac` (N × N, if given) of
/// ```text
///   ∫ N_a (Φ − Φⁿ)/Δt + θ [ D ∇Φ·∇N_a + N_a (c·∇Φ + β Φ ∇·u_G + R(Φ) − f) ]
///   + SUPG: ∫ τ (c·∇N_a) [ (Φ − Φⁿ)/Δt + θ (c·∇Φ + R(Φ) − f) + (1−θ)(c·∇Φⁿ + R(Φⁿ) − fⁿ) ]
/// ```
/// Steady (`dt = None`): no time term, θ = 1. Zero-order kinetics are
/// taken fully implicitly (their rate is constant where active, so this
/// costs no accuracy, and it keeps Φ ≥ 0). Returns the balance
/// integrals, already θ-weighted, and the smallest Jacobian determinant.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn cell_implicit<const D: usize, const N: usize>(
    e: &Q1<D, N>,
    new: &CellState<D, N>,
    phi_old: &[f64; N],
    model: &RegionModel,
    source_new: &dyn Fn(&[f64]) -> f64,
    source_old: &dyn Fn(&[f64]) -> f64,
    dt: Option<f64>,
    theta: f64,
    supg: bool,
    mut r: Option<&mut [f64; N]>,
    mut jac: Option<&mut [f64]>,
) -> (CellIntegrals, f64) {
    let theta = if dt.is_some() { theta } else { 1.0 };
    let convective = model.form == Form::Convective;
    let wt = Weights {
        theta,
        theta_r: if model.kinetics.implicit_only() { 1.0 } else { theta },
        inv_dt: dt.map_or(0.0, |d| 1.0 / d),
        beta: if convective { 0.0 } else { 1.0 },
    };
    if let Some(r) = r.as_deref_mut() {
        r.fill(0.0);
    }
    if let Some(j) = jac.as_deref_mut() {
        j[..N * N].fill(0.0);
    }
    let terms = cell_terms(new, model, r.is_some());
    let mut g = [[0.0; D]; N];
    let mut ints = CellIntegrals::default();
    let mut min_det = f64::INFINITY;
    let mut has_conv = false;
    // Non-symmetric (convective) part, N × N ≤ 64 entries, only where c ≠ 0.
    let mut conv_buf: [f64; 64];
    let conv: &mut [f64] = if terms.flows {
        conv_buf = [0.0; 64];
        &mut conv_buf[..N * N]
    } else {
        &mut []
    };
    // Cell size for τ from the volume.
    let h = if supg && terms.flows {
        let mut vol = 0.0;
        for q in 0..e.rule.len() {
            vol += e.gradients(q, new.x, &mut g) * e.rule.weights[q];
        }
        cell_size::<D>(vol)
    } else {
        0.0
    };
    for q in 0..e.rule.len() {
        let det = e.gradients(q, new.x, &mut g);
        min_det = min_det.min(det);
        let w = det * e.rule.weights[q];
        let nv = &e.values[q];
        let pt = Point::at(nv, &g, new, phi_old, &terms);
        let c_norm2 = pt.c_norm2();
        let tau = if supg && convective && c_norm2 > 0.0 {
            tau_supg(c_norm2.sqrt(), h, model.diffusivity, dt)
        } else {
            0.0
        };
        if let Some(r) = r.as_deref_mut() {
            let p = e.position(q, new.x);
            let old_source = || {
                if dt.is_some() && theta < 1.0 {
                    source_old(&p[..D])
                } else {
                    0.0
                }
            };
            let sources = (source_new(&p[..D]), &old_source as &dyn Fn() -> f64);
            point_residual(r, &mut ints, &pt, (nv, &g, w), model, wt, sources, tau);
        }
        if let Some(j) = jac.as_deref_mut() {
            has_conv |= point_jacobian(j, conv, &pt, (nv, &g, w), model, wt, tau, c_norm2);
        }
    }
    if let Some(j) = jac {
        for a in 0..N {
            for b in 0..a {
                j[a * N + b] = j[b * N + a];
            }
        }
        if has_conv {
            for k in 0..N * N {
                j[k] += conv[k];
            }
        }
    }
    (ints, min_det)
}

/// Explicit part (1 − θ)[ D ∇Φⁿ·∇N_a + N_a (c·∇Φⁿ + β Φⁿ ∇·u_G + R(Φⁿ) − fⁿ) ]
/// on the old configuration (no reaction for zero order, see
/// [`cell_implicit`]), and the old-level balance integrals, weighted.
pub fn cell_explicit<const D: usize, const N: usize>(
    e: &Q1<D, N>,
    old: &CellState<D, N>,
    model: &RegionModel,
    source_old: &dyn Fn(&[f64]) -> f64,
    theta: f64,
    r: &mut [f64; N],
) -> CellIntegrals {
    let wt = 1.0 - theta;
    let wr = if model.kinetics.implicit_only() { 0.0 } else { wt };
    r.fill(0.0);
    let mut g = [[0.0; D]; N];
    let mut ints = CellIntegrals::default();
    let convective = model.form == Form::Convective;
    let beta = if convective { 0.0 } else { 1.0 };
    for q in 0..e.rule.len() {
        let det = e.gradients(q, old.x, &mut g);
        let w = det * e.rule.weights[q];
        let nv = &e.values[q];
        let p = e.position(q, old.x);
        let mut phi = 0.0;
        let mut gphi = [0.0; D];
        let mut c = [0.0; D];
        let mut div_ug = 0.0;
        for a in 0..N {
            phi += nv[a] * old.phi[a];
            for i in 0..D {
                gphi[i] += g[a][i] * old.phi[a];
                if convective {
                    c[i] += nv[a] * (old.u[a][i] - old.ug[a][i]);
                }
                div_ug += g[a][i] * old.ug[a][i];
            }
        }
        let rate = model.kinetics.rate(phi);
        let f = source_old(&p[..D]);
        let mut c_gphi = 0.0;
        for i in 0..D {
            c_gphi += c[i] * gphi[i];
        }
        ints.reaction += wr * w * rate;
        ints.source += wt * w * f;
        ints.convection += wt * w * c_gphi;
        ints.dilatation += wt * w * beta * phi * div_ug;
        let pointwise = c_gphi + beta * phi * div_ug - f;
        for a in 0..N {
            let mut dot = 0.0;
            for i in 0..D {
                dot += gphi[i] * g[a][i];
            }
            r[a] += w * (wt * (model.diffusivity * dot + nv[a] * pointwise) + wr * nv[a] * rate);
        }
    }
    ints
}

/// `∫ N_a` over a cell: the lumped mass, for `Σ_a m_a Φ_a`-type integrals.
pub fn cell_mass_times<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64], phi: &[f64; N]) -> f64 {
    let mut g = [[0.0; D]; N];
    let mut total = 0.0;
    for q in 0..e.rule.len() {
        let det = e.gradients(q, x, &mut g);
        let v: f64 = (0..N).map(|a| e.values[q][a] * phi[a]).sum();
        total += det * e.rule.weights[q] * v;
    }
    total
}

/// Face terms of natural conditions: `∫ h N_a` into `load` and, for
/// Robin, `∫ α N_a N_b` into `matrix`; returns `∫ h`.
pub fn face_terms<const D: usize, const NF: usize>(
    e: &FaceQ1<D, NF>,
    x: &[f64],
    alpha: f64,
    h: impl Fn(&[f64; 3]) -> f64,
    matrix: Option<&mut [f64]>,
    load: &mut [f64],
) -> f64 {
    load[..NF].fill(0.0);
    let mut matrix = matrix;
    if let Some(m) = matrix.as_deref_mut() {
        m[..NF * NF].fill(0.0);
    }
    let mut total = 0.0;
    for q in 0..e.rule.len() {
        let (ds, _) = e.measure_and_normal(q, x);
        let w = ds * e.rule.weights[q];
        let p = e.position(q, x);
        let hv = h(&p);
        total += w * hv;
        let nv = &e.values[q];
        for a in 0..NF {
            load[a] += w * hv * nv[a];
        }
        if let Some(m) = matrix.as_deref_mut() {
            for a in 0..NF {
                for b in 0..NF {
                    m[a * NF + b] += w * alpha * nv[a] * nv[b];
                }
            }
        }
    }
    total
}
