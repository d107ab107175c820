//! Substrate transport over fluid ∪ biofilm (paper eqs. 14–18), one scalar
//! field Φ with piecewise coefficients on conforming meshes:
//!
//! ```text
//!   convective regions (fluid):    ∂Φ/∂t|χ + (u − u_G)·∇Φ − ∇·(D ∇Φ) + R(Φ) = f
//!   conservative regions (biofilm): dΦ/dt + Φ ∇·u_G   − ∇·(D ∇Φ) + R(Φ) = f
//! ```
//!
//! (in the biofilm the mesh moves with the material, u_S = u_G). Continuity
//! of Φ and of the flux across Γ hold by construction. One-step-θ in time,
//! Newton on the nonlinear kinetics with the consistent Jacobian, SUPG where
//! the convective velocity is non-zero, its own KSP under `-transport_`.
//!
//! Boundary conditions: Dirichlet Φ = g; Neumann D∇Φ·n = g (inflow
//! positive); Robin D∇Φ·n = α (g − Φ). Fluxes through Dirichlet boundaries
//! and through Γ are recovered from the residual, so the mass balance holds
//! to the solver tolerance.
//!
//! Layers: [`kernels`] (pointwise physics and element residual/Jacobian),
//! the assembly loops in this file, the solver options (prefix
//! `-transport_`, defaults in [`default_options`]).

use crate::case::{BoundaryField, BoundaryKind, KineticsKind, LoadedCase, TransportForm};
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::assembly::cell_local_into;
use crate::fem::csr::ScalarPattern;
use crate::fem::{DofLayout, FaceQ1, FieldDofs, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::snes::hint_for;
use crate::petsc::{Eval, GhostedVector, Int, Matrix, NonlinearProblem, Options, Snes, Tolerances, Vector};
use crate::physics::kinetics::Kinetics;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Default solver: CG with BoomerAMG (HMIS coarsening, ext+i
/// interpolation, symmetric SOR smoothing) for symmetric operators, GMRES
/// with the same AMG when convection makes the operator non-symmetric. The
/// strength threshold is the usual 0.25 in 2D; 3D Q1 stencils need a higher
/// one (0.8 measured best: 8, 9, 11 CG iterations from 16³ to 64³,
/// docs/performance.md).
pub fn default_options(dim: usize, symmetric: bool) -> String {
    let strong = if dim == 2 { 0.25 } else { 0.8 };
    let ksp = if symmetric { "cg" } else { "gmres" };
    format!(
        "-transport_ksp_type {ksp} -transport_pc_type hypre -transport_pc_hypre_type boomeramg \
-transport_ksp_rtol 1e-12 -transport_ksp_atol 1e-300 -transport_ksp_norm_type unpreconditioned \
-transport_pc_hypre_boomeramg_coarsen_type HMIS -transport_pc_hypre_boomeramg_interp_type ext+i \
-transport_pc_hypre_boomeramg_P_max 4 -transport_pc_hypre_boomeramg_agg_nl 0 \
-transport_pc_hypre_boomeramg_relax_type_all symmetric-SOR/Jacobi \
-transport_pc_hypre_boomeramg_strong_threshold {strong}"
    )
}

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

pub mod kernels {
    //! Element kernels: no PETSc, no mesh, only numbers.
    use super::{Form, RegionModel};
    use crate::fem::{FaceQ1, Q1};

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
        let theta_r = if model.kinetics.implicit_only() { 1.0 } else { theta };
        let inv_dt = dt.map_or(0.0, |d| 1.0 / d);
        if let Some(r) = r.as_deref_mut() {
            r.fill(0.0);
        }
        if let Some(j) = jac.as_deref_mut() {
            j[..N * N].fill(0.0);
        }
        let mut has_conv = false;
        let mut g = [[0.0; D]; N];
        let mut ints = CellIntegrals::default();
        let mut min_det = f64::INFINITY;
        let convective = model.form == Form::Convective;
        let beta = if convective { 0.0 } else { 1.0 };
        let dcoef = model.diffusivity;
        // Which terms this cell has (skip the work of absent ones).
        let mut moves = false;
        let mut flows = false;
        for a in 0..N {
            for i in 0..D {
                moves |= new.ug[a][i] != 0.0;
                flows |= convective && new.u[a][i] != new.ug[a][i];
            }
        }
        let want_r = r.is_some();
        // Non-symmetric (convective) part, N × N ≤ 64 entries, only where c ≠ 0.
        let mut conv_buf: [f64; 64];
        let conv: &mut [f64] = if flows {
            conv_buf = [0.0; 64];
            &mut conv_buf[..N * N]
        } else {
            &mut []
        };
        let need_phi = want_r || !model.kinetics.is_linear();
        // Cell size for τ from the volume.
        let h = if supg && flows {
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
            let (mut phi, mut phio) = (0.0, 0.0);
            let mut gphi = [0.0; D];
            let mut gphio = [0.0; D];
            let mut c = [0.0; D];
            let mut div_ug = 0.0;
            if need_phi {
                for a in 0..N {
                    phi += nv[a] * new.phi[a];
                }
            }
            if want_r {
                for a in 0..N {
                    phio += nv[a] * phi_old[a];
                    for i in 0..D {
                        gphi[i] += g[a][i] * new.phi[a];
                        gphio[i] += g[a][i] * phi_old[a];
                    }
                }
            }
            if flows {
                for a in 0..N {
                    for i in 0..D {
                        c[i] += nv[a] * (new.u[a][i] - new.ug[a][i]);
                    }
                }
            }
            if moves && !convective {
                for a in 0..N {
                    for i in 0..D {
                        div_ug += g[a][i] * new.ug[a][i];
                    }
                }
            }
            let mut c_norm2 = 0.0;
            for i in 0..D {
                c_norm2 += c[i] * c[i];
            }
            let tau = if supg && convective && c_norm2 > 0.0 {
                tau_supg(c_norm2.sqrt(), h, dcoef, dt)
            } else {
                0.0
            };
            if let Some(r) = r.as_deref_mut() {
                let p = e.position(q, new.x);
                let rate = model.kinetics.rate(phi);
                let f = source_new(&p[..D]);
                let (mut c_gphi, mut c_gphio) = (0.0, 0.0);
                for i in 0..D {
                    c_gphi += c[i] * gphi[i];
                    c_gphio += c[i] * gphio[i];
                }
                ints.reaction += theta_r * w * rate;
                ints.source += theta * w * f;
                ints.convection += theta * w * c_gphi;
                ints.dilatation += theta * w * beta * phi * div_ug;
                let pointwise = c_gphi + beta * phi * div_ug - f;
                let strong = if tau > 0.0 {
                    let fo = if dt.is_some() && theta < 1.0 {
                        source_old(&p[..D])
                    } else {
                        0.0
                    };
                    (phi - phio) * inv_dt
                        + theta * (c_gphi - f)
                        + theta_r * rate
                        + (1.0 - theta) * (c_gphio - fo)
                        + (1.0 - theta_r) * model.kinetics.rate(phio)
                } else {
                    0.0
                };
                for a in 0..N {
                    let mut dot = 0.0;
                    let mut c_ga = 0.0;
                    for i in 0..D {
                        dot += gphi[i] * g[a][i];
                        c_ga += c[i] * g[a][i];
                    }
                    r[a] += w
                        * (nv[a] * (phi - phio) * inv_dt
                            + theta * (dcoef * dot + nv[a] * pointwise)
                            + theta_r * nv[a] * rate
                            + tau * c_ga * strong);
                }
            }
            if let Some(j) = jac.as_deref_mut() {
                let drate = model.kinetics.derivative(phi);
                // Symmetric part: time, diffusion, reaction, dilatation.
                let wm = w * (inv_dt + theta_r * drate + theta * beta * div_ug);
                let wd = w * theta * dcoef;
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
                // Convection and its streamline test functions (not symmetric).
                if c_norm2 > 0.0 {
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
                    has_conv = true;
                }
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
}

#[derive(Debug, Clone)]
enum BcKind {
    Dirichlet,
    Neumann,
    Robin(f64),
}

#[derive(Debug, Clone)]
struct Bc {
    tags: Vec<u32>,
    kind: BcKind,
    value: Expr,
}

/// The balance of one time step (all terms integrated over the step):
/// `mass_change = inflow − reaction + source` up to the solver tolerance.
#[derive(Debug, Clone, Copy, Default)]
pub struct Balance {
    /// Change of ∫Φ (including the dilatation of conservative regions).
    pub mass_change: f64,
    /// Net inflow through the boundary: Dirichlet (from the residual),
    /// Neumann/Robin data, and convective outflow subtracted.
    pub inflow: f64,
    /// Substrate consumed by the kinetics.
    pub reaction: f64,
    /// Volume sources.
    pub source: f64,
}

impl Balance {
    pub fn sum(&self) -> f64 {
        self.mass_change - self.inflow + self.reaction - self.source
    }
    pub fn largest_term(&self) -> f64 {
        self.mass_change
            .abs()
            .max(self.inflow.abs())
            .max(self.reaction.abs())
            .max(self.source.abs())
    }
}

/// What one step did: its nonlinear solve and its mass balance.
#[derive(Debug, Clone, Default)]
pub struct TransportStep {
    pub solve: crate::physics::StepReport,
    pub balance: Balance,
    /// Inflow over the step per boundary condition (named by its first
    /// tag), in case order: Dirichlet from the residual, Neumann/Robin from
    /// their data.
    pub boundary_inflow: Vec<(String, f64)>,
    /// Substrate that entered the biofilm through Γ over the step.
    pub interface_inflow: Option<f64>,
}

/// Wall seconds per phase (this rank).
#[derive(Debug, Clone, Copy, Default)]
pub struct Timings {
    pub matrix_setup: f64,
    /// Residual element loops (and balance integrals).
    pub assembly: f64,
    /// Jacobian: element kernels, scatter into the local CSR image, copy
    /// into PETSc's arrays; and how many times.
    pub jacobian_assembly: f64,
    pub jacobian_assemblies: usize,
    /// KSPSetUp (AMG hierarchy) and KSPSolve.
    pub solve: f64,
}

/// Integral errors against an exact solution.
#[derive(Debug, Clone, Copy)]
pub struct Errors {
    pub l2: f64,
    pub h1: f64,
}

/// The kinetics a material asks for.
pub fn kinetics_of(m: &crate::case::Material) -> Kinetics {
    match m.kinetics {
        KineticsKind::Zero => Kinetics::Zero {
            k: m.rate,
            cutoff: m.zero_order_cutoff.unwrap_or(1e-6 * m.half_saturation),
        },
        KineticsKind::First => Kinetics::First {
            k: m.rate,
            half_saturation: m.half_saturation,
        },
        KineticsKind::Monod => Kinetics::Monod {
            k: m.rate,
            half_saturation: m.half_saturation,
        },
        _ if m.reaction_rate > 0.0 => Kinetics::First {
            k: m.reaction_rate,
            half_saturation: 1.0,
        },
        _ => Kinetics::None,
    }
}

pub struct Transport<'m> {
    mesh: &'m LocalMesh,
    comm: &'m SimpleCommunicator,
    pub layout: DofLayout,
    regions: Vec<RegionModel>,
    bcs: Vec<Bc>,
    theta: f64,
    dt: Option<f64>,
    supg: bool,
    pattern: ScalarPattern,
    jac: Matrix,
    /// Newton (SNES) with its linear solver, prefix `-transport_`; taken out
    /// of the solver while it solves.
    snes: Option<Snes>,
    /// Φ at the new level (solved for) and Φⁿ (local values).
    pub phi: GhostedVector,
    phi_old: Vec<f64>,
    /// Node coordinates at the old and new levels (local nodes × dim).
    pub x_old: Vec<f64>,
    pub x_new: Vec<f64>,
    /// Where a step's integrals are evaluated: x^{n+θ} = θ x^{n+1} + (1−θ) x^n
    /// (one configuration for every term keeps Crank–Nicolson second order
    /// on a moving mesh; on a fixed mesh it is the mesh).
    x_eval: Vec<f64>,
    /// Nodal fluid velocity u (old and new level) and grid velocity u_G.
    pub u_old: Vec<f64>,
    pub u_new: Vec<f64>,
    pub ug: Vec<f64>,
    velocity: Vec<Expr>,
    motion: Option<Vec<Expr>>,
    /// Positions and velocities come from another solver (the FSI step)
    /// through [`Transport::set_flow`] instead of expressions.
    external: bool,
    dirichlet_rows: Vec<Int>,
    /// Owned Dirichlet rows by boundary condition tag name.
    dirichlet_tag_of_row: Vec<usize>,
    dirichlet_tag_names: Vec<String>,
    pub timings: Timings,
    pub min_jacobian: f64,
    /// Largest |J Φ| (free rows) at the start of a Newton loop so far.
    residual_scale: f64,
    /// The interface Γ: its tag, which owned nodes lie on it, their lumped
    /// areas ∫_Γ N_a, and the last step's nodal flux into the biofilm.
    interface_tag: Option<u32>,
    interface_node: Vec<bool>,
    interface_area: Vec<f64>,
    interface_flux: Vec<f64>,
}

macro_rules! by_dim {
    ($dim:expr, $f:ident ( $($arg:expr),* )) => {
        if $dim == 2 { $f::<2, 4, 2>($($arg),*) } else { $f::<3, 8, 4>($($arg),*) }
    };
    // With one more const parameter (e.g. whether the residual is wanted).
    ($dim:expr, $f:ident :: <$flag:literal> ( $($arg:expr),* )) => {
        if $dim == 2 { $f::<2, 4, 2, $flag>($($arg),*) } else { $f::<3, 8, 4, $flag>($($arg),*) }
    };
}

/// The last residual of a step's nonlinear solve: its state (local
/// values), the residual with the Dirichlet rows (for the balance) and
/// the step's integrals.
struct LastResidual {
    x: Vec<f64>,
    f: Vector,
    ints: [f64; 4],
}

/// One step's nonlinear problem for SNES: the θ-scheme residual in Φⁿ⁺¹
/// (zero on Dirichlet rows, whose Jacobian rows are the identity).
struct StepProblem<'a, 'm> {
    tr: &'a mut Transport<'m>,
    r_old: &'a [f64],
    /// The values of the owned Dirichlet rows at the new level.
    constrained: Vec<f64>,
    t: f64,
    t_new: f64,
    last: Option<LastResidual>,
    first_jacobian: bool,
}

impl StepProblem<'_, '_> {
    /// Φ = x, with the Dirichlet values, in the solver's ghosted vector;
    /// its local values.
    fn local_of(&mut self, x: &Vector) -> Result<Vec<f64>> {
        self.tr.phi.vector_mut().copy_from(x)?;
        let start = self.tr.layout.rank_start;
        super::impose_rows(
            self.tr.phi.vector_mut(),
            &self.tr.dirichlet_rows,
            &self.constrained,
            start,
        )?;
        self.tr.phi.update_ghosts()?;
        let mut local = Vec::new();
        self.tr.phi.read_local_into(&mut local)?;
        Ok(local)
    }

    fn residual_into(&mut self, x: &Vector, f: &mut Vector) -> Result<Eval> {
        let local = self.local_of(x)?;
        let tr = &mut *self.tr;
        let t0 = std::time::Instant::now();
        let (fl, jv, ints, min_det) = by_dim!(
            tr.mesh.dim,
            assemble_implicit::<true>(tr, &local, self.r_old, self.t, self.t_new, false, None)
        );
        debug_assert!(jv.is_none());
        let mut md = 0.0f64;
        tr.comm.all_reduce_into(&min_det, &mut md, SystemOperation::min());
        tr.min_jacobian = tr.min_jacobian.min(md);
        if md <= 0.0 {
            return Ok(Eval::Outside(format!(
                "a cell is inverted at t = {:.6e} (Jacobian {md:.3e}): the mesh motion is too large",
                self.t_new
            )));
        }
        let full = tr.local_to_global(&fl)?;
        f.copy_from(&full)?;
        let start = tr.layout.rank_start;
        super::constraint_residual(f, x, &tr.dirichlet_rows, &self.constrained, start)?;
        tr.timings.assembly += t0.elapsed().as_secs_f64();
        self.last = Some(LastResidual {
            x: local,
            f: full,
            ints,
        });
        Ok(Eval::Ok)
    }

    fn jacobian_into(&mut self, x: &Vector) -> Result<()> {
        let local = self.local_of(x)?;
        let tr = &mut *self.tr;
        tr.assemble_jacobian(&local, self.r_old, self.t, self.t_new)?;
        if std::mem::take(&mut self.first_jacobian) {
            // Size of the terms that cancel in F: |J Φ| on the free rows;
            // its round-off level is the absolute tolerance.
            let mut jphi = Vector::new(tr.comm, tr.layout.n_owned)?;
            tr.jac.mult(x, &mut jphi)?;
            tr.zero_dirichlet(&mut jphi)?;
            tr.residual_scale = tr.residual_scale.max(jphi.norm2()?);
        }
        let zero = Vector::new(tr.comm, tr.layout.n_owned)?;
        let mut b = Vector::new(tr.comm, tr.layout.n_owned)?;
        tr.jac.zero_rows_columns(&tr.dirichlet_rows, 1.0, &zero, &mut b)?;
        Ok(())
    }
}

impl NonlinearProblem for StepProblem<'_, '_> {
    fn residual(&mut self, x: &Vector, f: &mut Vector) -> std::result::Result<Eval, String> {
        self.residual_into(x, f).map_err(|e| e.0)
    }

    fn jacobian(&mut self, x: &Vector, _j: &mut Matrix) -> std::result::Result<Eval, String> {
        self.jacobian_into(x).map(|_| Eval::Ok).map_err(|e| e.0)
    }

    fn absolute_tolerance(&self) -> Option<f64> {
        // The round-off level of the largest terms of the run (a state that
        // is already converged, or has decayed to nothing); never 0, so an
        // exact state converges at once.
        Some((1e-14 * self.tr.residual_scale).max(f64::MIN_POSITIVE))
    }

    fn precheck(&mut self, x: &Vector, y: &mut Vector) -> std::result::Result<bool, String> {
        let step = self.tr.positivity_step(x, y).map_err(|e| e.0)?;
        if step < 1.0 {
            y.scale(step).map_err(|e| e.to_string())?;
        }
        Ok(step < 1.0)
    }
}

impl<'m> Transport<'m> {
    pub fn new(
        case: &LoadedCase,
        mesh: &'m LocalMesh,
        layout: DofLayout,
        comm: &'m SimpleCommunicator,
    ) -> Result<Self> {
        Self::build(case, mesh, layout, comm, false)
    }

    /// Transport on the kinematics of another solver: before each step,
    /// [`Transport::set_flow`] gives the node positions and velocities.
    pub fn coupled(
        case: &LoadedCase,
        mesh: &'m LocalMesh,
        layout: DofLayout,
        comm: &'m SimpleCommunicator,
    ) -> Result<Self> {
        Self::build(case, mesh, layout, comm, true)
    }

    fn build(
        case: &LoadedCase,
        mesh: &'m LocalMesh,
        layout: DofLayout,
        comm: &'m SimpleCommunicator,
        external: bool,
    ) -> Result<Self> {
        let c = &case.case;
        let dim = mesh.dim;
        let mut regions = Vec::new();
        for name in &mesh.regions {
            let m = &c.materials[name];
            let kinetics = kinetics_of(m);
            let form = match m.form {
                TransportForm::Conservative => Form::Conservative,
                TransportForm::Convective => Form::Convective,
            };
            regions.push(RegionModel {
                diffusivity: m.diffusivity,
                kinetics,
                form,
                source: case.expr(&format!("materials.{name}.source"), &m.source)?,
            });
        }
        let mut bcs = Vec::new();
        // Growth cases also list the flow's conditions.
        for (i, b) in c
            .boundary
            .iter()
            .enumerate()
            .filter(|(_, b)| b.field != Some(BoundaryField::Flow))
        {
            let kind = match b.kind {
                BoundaryKind::Dirichlet => BcKind::Dirichlet,
                BoundaryKind::Neumann => BcKind::Neumann,
                BoundaryKind::Robin | BoundaryKind::Slip => BcKind::Robin(b.coefficient),
            };
            let tags = b
                .tags
                .iter()
                .map(|t| mesh.boundary_id(t).expect("tags validated against the mesh"))
                .collect();
            bcs.push(Bc {
                tags,
                kind,
                value: case.expr(&format!("boundary[{i}].value"), &b.value)?,
            });
        }
        let velocity: Vec<Expr> = c
            .transport
            .velocity
            .iter()
            .enumerate()
            .map(|(i, v)| case.expr(&format!("transport.velocity[{i}]"), v))
            .collect::<std::result::Result<_, _>>()?;
        let motion = match &c.mesh_motion {
            Some(mm) => Some(
                mm.displacement
                    .iter()
                    .enumerate()
                    .map(|(i, v)| case.expr(&format!("mesh_motion.displacement[{i}]"), v))
                    .collect::<std::result::Result<Vec<_>, _>>()?,
            ),
            None => None,
        };
        // Reaction Jacobians are symmetric; convection (u or a moving mesh) is not.
        let symmetric =
            velocity.iter().all(|v| v.is_constant() && v.eval(&[], 0.0) == 0.0) && motion.is_none() && !external;
        Options::insert_defaults(&c.solver.options)?;
        Options::insert_defaults(&default_options(dim, symmetric))?;

        let t0 = std::time::Instant::now();
        let pattern = ScalarPattern::build(mesh, &layout.fields[0]).map_err(Error::input)?;
        let zeros = vec![0.0; pattern.n_values()];
        let jac = Matrix::from_local_csr(
            comm,
            layout.n_owned,
            &pattern.row_dof,
            &pattern.row_start,
            &pattern.cols,
            &zeros,
        )?;
        let matrix_setup = t0.elapsed().as_secs_f64();
        let tolerances = Tolerances {
            rtol: c.solver.newton_rtol,
            atol: 0.0,
            max_it: c.solver.newton_max_iterations,
        };
        let mut snes = Snes::new(comm, "transport_", layout.n_owned, tolerances)?;
        snes.set_jacobian(&jac)?;
        snes.set_from_options()?;
        let phi = GhostedVector::new(comm, layout.n_owned, &layout.ghosts)?;
        let nloc = mesh.n_nodes();
        let mut s = Transport {
            mesh,
            comm,
            layout,
            regions,
            bcs,
            theta: c.time.theta,
            dt: if c.time.steady { None } else { Some(c.time.dt) },
            supg: c.transport.supg,
            pattern,
            jac,
            snes: Some(snes),
            phi,
            phi_old: Vec::new(),
            x_old: mesh.coords.clone(),
            x_new: mesh.coords.clone(),
            x_eval: mesh.coords.clone(),
            u_old: vec![0.0; nloc * dim],
            u_new: vec![0.0; nloc * dim],
            ug: vec![0.0; nloc * dim],
            velocity,
            motion,
            external,
            dirichlet_rows: Vec::new(),
            dirichlet_tag_of_row: Vec::new(),
            dirichlet_tag_names: Vec::new(),
            timings: Timings {
                matrix_setup,
                ..Timings::default()
            },
            min_jacobian: f64::INFINITY,
            residual_scale: 0.0,
            interface_tag: mesh.boundary_id(&c.mesh.interface),
            interface_node: vec![false; mesh.n_owned_nodes],
            interface_area: vec![0.0; mesh.n_owned_nodes],
            interface_flux: vec![0.0; mesh.n_owned_nodes],
        };
        s.find_dirichlet_rows()?;
        s.interface_areas()?;
        s.set_kinematics(0.0, None);
        s.x_old = s.x_new.clone();
        s.u_old = s.u_new.clone();
        Ok(s)
    }

    fn field(&self) -> &FieldDofs {
        &self.layout.fields[0]
    }

    pub fn is_transient(&self) -> bool {
        self.dt.is_some()
    }

    /// Owned rows constrained by Dirichlet conditions (found on any rank's
    /// faces), and which condition's first tag each belongs to.
    fn find_dirichlet_rows(&mut self) -> Result<()> {
        let mut marker = Vector::new(self.comm, self.layout.n_owned)?;
        marker.set_all(0.0)?;
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        // Tag index + 1 so that 0 means free; the larger index wins at corners.
        for (bi, b) in self.bcs.iter().enumerate() {
            if !matches!(b.kind, BcKind::Dirichlet) {
                continue;
            }
            for f in 0..self.mesh.n_faces() {
                if b.tags.contains(&self.mesh.face_tag[f]) {
                    for &n in self.mesh.face(f) {
                        idx.push(self.field().node_dof[n]);
                        val.push((bi + 1) as f64);
                    }
                }
            }
        }
        marker.set_values(&idx, &val)?;
        marker.assemble()?;
        let start = self.layout.rank_start as Int;
        let (rows, tags): (Vec<Int>, Vec<usize>) = marker.read(|v| {
            v.iter()
                .enumerate()
                .filter(|(_, &x)| x != 0.0)
                .map(|(i, &x)| (start + i as Int, x as usize - 1))
                .unzip()
        })?;
        self.dirichlet_rows = rows;
        self.dirichlet_tag_of_row = tags;
        self.dirichlet_tag_names = self
            .bcs
            .iter()
            .map(|b| self.mesh.boundaries[b.tags[0] as usize].clone())
            .collect();
        Ok(())
    }

    /// Lumped interface areas ∫_Γ N_a of the owned nodes (summed over ranks).
    fn interface_areas(&mut self) -> Result<()> {
        let Some(tag) = self.interface_tag else { return Ok(()) };
        let mut v = Vector::new(self.comm, self.layout.n_owned)?;
        v.set_all(0.0)?;
        let (idx, val) = by_dim!(self.mesh.dim, face_areas(self, tag));
        v.add_values(&idx, &val)?;
        v.assemble()?;
        let field = self.field().clone();
        let start = self.layout.rank_start;
        let n_owned = self.mesh.n_owned_nodes;
        let (nodes, areas): (Vec<bool>, Vec<f64>) = v.read(|a| {
            (0..n_owned)
                .map(|n| {
                    let area = a[field.node_dof[n] as usize - start];
                    (area > 0.0, area)
                })
                .unzip()
        })?;
        self.interface_node = nodes;
        self.interface_area = areas;
        Ok(())
    }

    /// Mesh position and nodal velocities at time `t`; with `dt`, the grid
    /// velocity is the position change over the step (so a uniform field is
    /// transported exactly).
    fn set_kinematics(&mut self, t: f64, dt: Option<f64>) {
        let d = self.mesh.dim;
        for n in 0..self.mesh.n_nodes() {
            let xref = self.mesh.node(n);
            for i in 0..d {
                let disp = self.motion.as_ref().map_or(0.0, |m| m[i].eval(xref, t));
                self.x_new[n * d + i] = xref[i] + disp;
            }
            let xcur: Vec<f64> = self.x_new[n * d..(n + 1) * d].to_vec();
            for i in 0..d {
                self.u_new[n * d + i] = self.velocity.get(i).map_or(0.0, |v| v.eval(&xcur, t));
                self.ug[n * d + i] = match dt {
                    Some(dt) if self.motion.is_some() => (self.x_new[n * d + i] - self.x_old[n * d + i]) / dt,
                    _ => 0.0,
                };
            }
        }
    }

    /// Dirichlet values at time `t` written into `v` (owned rows of the constrained dofs).
    fn dirichlet_values(&self, t: f64) -> Result<Vector> {
        let mut v = Vector::new(self.comm, self.layout.n_owned)?;
        v.set_all(0.0)?;
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let d = self.mesh.dim;
        for b in &self.bcs {
            if !matches!(b.kind, BcKind::Dirichlet) {
                continue;
            }
            for f in 0..self.mesh.n_faces() {
                if b.tags.contains(&self.mesh.face_tag[f]) {
                    for &n in self.mesh.face(f) {
                        idx.push(self.field().node_dof[n]);
                        val.push(b.value.eval(&self.x_new[n * d..(n + 1) * d], t));
                    }
                }
            }
        }
        v.set_values(&idx, &val)?;
        v.assemble()?;
        Ok(v)
    }

    /// Set Φ to the initial condition (Dirichlet values at t = 0 imposed).
    pub fn set_initial(&mut self, init: &Expr) -> Result<()> {
        let field = self.field().clone();
        let start = self.layout.rank_start;
        let d = self.mesh.dim;
        let x = self.x_new.clone();
        let n_owned = self.mesh.n_owned_nodes;
        self.phi.vector_mut().write(|v| {
            for n in 0..n_owned {
                if field.node_dof[n] >= 0 {
                    v[field.node_dof[n] as usize - start] = init.eval(&x[n * d..(n + 1) * d], 0.0);
                }
            }
        })?;
        let dv = self.dirichlet_values(0.0)?;
        self.impose(&dv)?;
        self.phi.update_ghosts()?;
        self.phi.read_local_into(&mut self.phi_old)?;
        Ok(())
    }

    /// Copy the Dirichlet values of `dv` into Φ.
    fn impose(&mut self, dv: &Vector) -> Result<()> {
        let start = self.layout.rank_start;
        let rows: Vec<usize> = self.dirichlet_rows.iter().map(|&r| r as usize - start).collect();
        let vals: Vec<f64> = dv.read(|v| rows.iter().map(|&i| v[i]).collect())?;
        self.phi.vector_mut().write(|p| {
            for (&i, &v) in rows.iter().zip(&vals) {
                p[i] = v;
            }
        })?;
        Ok(())
    }

    /// Solve the steady problem, or advance one step from `t` to `t + dt`.
    pub fn step(&mut self, t: f64) -> Result<TransportStep> {
        let (t_new, dt) = match self.dt {
            Some(dt) => (t + dt, Some(dt)),
            None => (t, None),
        };
        // Old level: positions and velocities of the last step (with
        // external kinematics, `set_flow` has done this).
        if !self.external {
            if dt.is_some() {
                self.x_old = self.x_new.clone();
                self.u_old = self.u_new.clone();
            }
            self.set_kinematics(t_new, dt);
        }
        if self.mesh_moves() {
            self.interface_areas()?;
        }
        let th = if dt.is_some() { self.theta } else { 1.0 };
        self.x_eval = self
            .x_new
            .iter()
            .zip(&self.x_old)
            .map(|(n, o)| th * n + (1.0 - th) * o)
            .collect();
        let t0 = std::time::Instant::now();
        // Explicit part of the θ-scheme (old configuration, Φⁿ).
        let (r_old, old_ints) = if dt.is_some() && self.theta < 1.0 {
            by_dim!(self.mesh.dim, assemble_explicit(self, t, None))?
        } else {
            (vec![0.0; self.layout.n_local()], [0.0; 4])
        };
        let natural_old = if dt.is_some() && self.theta < 1.0 {
            self.natural_inflow(&self.x_eval, &self.phi_old, t)?
        } else {
            vec![0.0; self.bcs.len()]
        };
        self.timings.assembly += t0.elapsed().as_secs_f64();

        // Newton (SNES) from Φⁿ with the new Dirichlet values.
        let dv = self.dirichlet_values(t_new)?;
        self.impose(&dv)?;
        self.phi.update_ghosts()?;
        let mut snes = self.snes.take().expect("the transport's SNES");
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.phi.vector())?;
        let clock = std::time::Instant::now();
        let (assembly_before, jacobian_before) = (self.timings.assembly, self.timings.jacobian_assembly);
        let start = self.layout.rank_start;
        let constrained: Vec<f64> =
            dv.read(|v| self.dirichlet_rows.iter().map(|&r| v[r as usize - start]).collect())?;
        let mut problem = StepProblem {
            tr: self,
            r_old: &r_old,
            constrained,
            t,
            t_new,
            last: None,
            first_jacobian: true,
        };
        let solved = snes.solve(&mut problem, &mut x);
        let last = problem.last.take();
        let constrained = std::mem::take(&mut problem.constrained);
        self.snes = Some(snes);
        let outcome = solved.map_err(Error::runtime)?;
        let callbacks = (self.timings.assembly - assembly_before) + (self.timings.jacobian_assembly - jacobian_before);
        self.timings.solve += (clock.elapsed().as_secs_f64() - callbacks).max(0.0);
        if !outcome.converged() {
            return Err(Error::runtime(format!(
                "transport: the nonlinear solve at t = {t_new:.6e} did not converge ({} {}){}",
                outcome.reason_name,
                outcome.history(),
                hint_for(outcome.reason)
            )));
        }
        // The solution holds its constrained values exactly (the solve
        // meets them to its tolerance only); so does the state of the last
        // residual evaluation, which is then the solution's.
        self.phi.vector_mut().copy_from(&x)?;
        let start = self.layout.rank_start;
        super::impose_rows(self.phi.vector_mut(), &self.dirichlet_rows, &constrained, start)?;
        self.phi.update_ghosts()?;
        let mut local = Vec::new();
        self.phi.read_local_into(&mut local)?;
        let reusable = super::on_every_rank(self.comm, matches!(&last, Some(l) if l.x == local));
        let (f_vec, last_ints) = match last {
            Some(l) if reusable => (l.f, l.ints),
            _ => {
                let (f, _, ints, _) = by_dim!(
                    self.mesh.dim,
                    assemble_implicit::<true>(self, &local, &r_old, t, t_new, false, None)
                );
                (self.local_to_global(&f)?, ints)
            }
        };
        let mut report = TransportStep {
            solve: crate::physics::StepReport::of_solve(outcome),
            ..TransportStep::default()
        };
        // Balance of the step. Dirichlet inflow = Δt Σ_D F_i.
        let scale = dt.unwrap_or(1.0);
        let theta = if dt.is_some() { self.theta } else { 1.0 };
        let (inflow_d, per_bc_d) = self.dirichlet_inflow(&f_vec)?;

        let natural_new = self.natural_inflow(&self.x_eval, &local, t_new)?;
        // Natural inflow per condition over the step.
        let natural: Vec<f64> = natural_new
            .iter()
            .zip(&natural_old)
            .map(|(n, o)| scale * (theta * n + (1.0 - theta) * o))
            .collect();
        // The kernels return θ-weighted integrals.
        let mut ints = [0.0; 4];
        for i in 0..4 {
            ints[i] = last_ints[i] + old_ints[i];
        }
        let mut reduced = [0.0; 4];
        self.comm
            .all_reduce_into(&ints[..], &mut reduced[..], SystemOperation::sum());
        ints = reduced;
        let [reaction, source, convection, dilatation] = ints;
        let mass_change = if dt.is_some() {
            self.mass_change(&local)? + scale * dilatation
        } else {
            0.0
        };
        report.balance = Balance {
            mass_change,
            inflow: scale * inflow_d + natural.iter().sum::<f64>() - scale * convection,
            reaction: scale * reaction,
            source: scale * source,
        };
        report.boundary_inflow = self
            .bcs
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let v = if matches!(b.kind, BcKind::Dirichlet) {
                    scale * per_bc_d[i]
                } else {
                    natural[i]
                };
                (self.mesh.boundaries[b.tags[0] as usize].clone(), v)
            })
            .collect();
        if let Some(flux) = self.biofilm_inflow(&local, t, t_new)? {
            self.interface_flux = flux;
            report.interface_inflow = Some(scale * self.interface_total()?);
        }
        self.phi.read_local_into(&mut self.phi_old)?;
        info_step(&report);
        Ok(report)
    }

    /// Assemble the Jacobian at `local` into the PETSc matrix (timed as
    /// the matrix assembly: kernels, scatter, copy into PETSc).
    fn assemble_jacobian(&mut self, local: &[f64], r_old: &[f64], t: f64, t_new: f64) -> Result<()> {
        let t0 = std::time::Instant::now();
        let (_, jv, _, _) = by_dim!(
            self.mesh.dim,
            assemble_implicit::<false>(self, local, r_old, t, t_new, true, None)
        );
        let p = &self.pattern;
        self.jac
            .update_from_local_csr(&p.row_dof, &p.row_start, &p.cols, &jv.expect("Jacobian requested"))?;
        self.timings.jacobian_assembly += t0.elapsed().as_secs_f64();
        self.timings.jacobian_assemblies += 1;
        Ok(())
    }

    /// A nodal velocity array, or nothing when there is neither flow nor
    /// mesh motion (so the kernels skip those terms).
    fn kin<'a>(&self, v: &'a [f64]) -> &'a [f64] {
        if self.velocity.is_empty() && self.motion.is_none() && !self.external {
            &[]
        } else {
            v
        }
    }

    /// True when the interface flux into a biofilm is computed.
    pub fn has_interface(&self) -> bool {
        self.interface_tag.is_some() && self.regions.iter().any(|r| r.form == Form::Conservative)
    }

    /// Substrate flux into the conservative (biofilm) regions at the nodes of
    /// the interface Γ, recovered from the residual of the biofilm cells
    /// alone (rate per node); None without biofilm or interface.
    fn biofilm_inflow(&self, local: &[f64], t_old: f64, t_new: f64) -> Result<Option<Vec<f64>>> {
        let has_biofilm = self.regions.iter().any(|r| r.form == Form::Conservative);
        if !has_biofilm || self.interface_tag.is_none() {
            return Ok(None);
        }
        let only = Some(Form::Conservative);
        let (r_old, _) = if self.dt.is_some() && self.theta < 1.0 {
            by_dim!(self.mesh.dim, assemble_explicit(self, t_old, only))?
        } else {
            (vec![0.0; self.layout.n_local()], [0.0; 4])
        };
        let (r, _, _, _) = by_dim!(
            self.mesh.dim,
            assemble_implicit::<true>(self, local, &r_old, t_old, t_new, false, only)
        );
        let global = self.local_to_global(&r)?;
        let field = self.field();
        let start = self.layout.rank_start;
        let flux = global.read(|v| {
            (0..self.mesh.n_owned_nodes)
                .map(|n| {
                    if self.interface_node[n] {
                        v[field.node_dof[n] as usize - start]
                    } else {
                        0.0
                    }
                })
                .collect()
        })?;
        Ok(Some(flux))
    }

    /// Σ over interface nodes of the nodal flux into the biofilm (all ranks).
    fn interface_total(&self) -> Result<f64> {
        let local: f64 = self.interface_flux.iter().sum();
        let mut g = 0.0f64;
        self.comm.all_reduce_into(&local, &mut g, SystemOperation::sum());
        Ok(g)
    }

    /// Flux density J (per unit area, into the biofilm) at the owned
    /// nodes: the nodal flux over the lumped interface area ∫_Γ N_a; zero
    /// away from Γ. This is what the growth law reads.
    pub fn interface_flux_density(&self) -> Vec<f64> {
        self.interface_flux
            .iter()
            .zip(&self.interface_area)
            .map(|(j, a)| if *a > 0.0 { j / a } else { 0.0 })
            .collect()
    }

    /// Fraction of the Newton update that keeps Φ ≥ 0 where it is positive
    /// (Monod and zero-order rates switch off at 0 and the update from a
    /// linearisation can overshoot it). 1 for the other kinetics.
    /// The largest fraction (at most 1) of the update `x − y` (a Newton
    /// search direction `y`) that keeps a positive Φ positive, where the
    /// kinetics need it.
    fn positivity_step(&self, x: &Vector, y: &Vector) -> Result<f64> {
        let limited = self
            .regions
            .iter()
            .any(|r| matches!(r.kinetics, Kinetics::Monod { .. } | Kinetics::Zero { .. }));
        if !limited {
            return Ok(1.0);
        }
        let mut step = 1.0f64;
        x.read(|p| {
            y.read(|d| {
                for (pi, di) in p.iter().zip(d) {
                    if *pi > 0.0 && pi - di < 0.0 {
                        step = step.min(0.99 * pi / di);
                    }
                }
            })
        })??;
        let mut global = 1.0f64;
        self.comm.all_reduce_into(&step, &mut global, SystemOperation::min());
        Ok(global)
    }

    /// Inflow through the Dirichlet boundaries (rate), in total and per
    /// condition: the residual of a constrained row is ∮ D∇Φ·n N_a, the
    /// flux that holds the prescribed value.
    fn dirichlet_inflow(&self, f: &Vector) -> Result<(f64, Vec<f64>)> {
        let start = self.layout.rank_start;
        let mut per = vec![0.0; self.dirichlet_tag_names.len()];
        f.read(|v| {
            for (k, &r) in self.dirichlet_rows.iter().enumerate() {
                per[self.dirichlet_tag_of_row[k]] += v[r as usize - start];
            }
        })?;
        let mut total = vec![0.0; per.len()];
        self.comm
            .all_reduce_into(&per[..], &mut total[..], SystemOperation::sum());
        let sum: f64 = total.iter().sum();
        Ok((sum, total))
    }

    /// ∫ of the Neumann/Robin inflow per condition at time `t` on
    /// configuration `x` (rate, all ranks).
    fn natural_inflow(&self, x: &[f64], phi_local: &[f64], t: f64) -> Result<Vec<f64>> {
        let v = by_dim!(self.mesh.dim, natural_flux(self, x, phi_local, t));
        let mut g = vec![0.0; v.len()];
        self.comm.all_reduce_into(&v[..], &mut g[..], SystemOperation::sum());
        Ok(g)
    }

    /// 1ᵀ M (Φ − Φⁿ) on the new configuration.
    fn mass_change(&self, local: &[f64]) -> Result<f64> {
        let diff: Vec<f64> = local.iter().zip(&self.phi_old).map(|(a, b)| a - b).collect();
        let v = by_dim!(self.mesh.dim, integrate_local(self, &self.x_eval, &diff, None));
        let mut g = 0.0f64;
        self.comm.all_reduce_into(&v, &mut g, SystemOperation::sum());
        Ok(g)
    }

    /// ∫Φ over each region (current configuration), all ranks.
    pub fn region_masses(&self) -> Result<Vec<(String, f64)>> {
        let local = self.local_values()?;
        let mut out = Vec::new();
        for (r, name) in self.mesh.regions.iter().enumerate() {
            let v = by_dim!(
                self.mesh.dim,
                integrate_local(self, &self.x_new, &local, Some(r as u32))
            );
            let mut g = 0.0f64;
            self.comm.all_reduce_into(&v, &mut g, SystemOperation::sum());
            out.push((name.clone(), g));
        }
        Ok(out)
    }

    /// Zero the owned Dirichlet rows of `v`.
    fn zero_dirichlet(&self, v: &mut Vector) -> Result<()> {
        super::zero_rows(v, &self.dirichlet_rows, self.layout.rank_start)
    }

    /// Sum a local (owned + ghost) vector into a global one.
    fn local_to_global(&self, local: &[f64]) -> Result<Vector> {
        super::local_to_global(self.comm, &self.layout, local)
    }

    pub fn local_values(&self) -> Result<Vec<f64>> {
        let mut v = Vec::new();
        self.phi.read_local_into(&mut v)?;
        Ok(v)
    }

    /// Values at owned nodes, in the order of the output file.
    pub fn owned_node_values(&self) -> Result<Vec<f64>> {
        let local = self.local_values()?;
        let f = self.field();
        Ok((0..self.mesh.n_owned_nodes)
            .map(|n| {
                if f.node_local[n] >= 0 {
                    local[f.node_local[n] as usize]
                } else {
                    0.0
                }
            })
            .collect())
    }

    /// max over nodes of |Φ − exact(x)| (all ranks).
    pub fn max_nodal_deviation(&self, exact: impl Fn(&[f64]) -> f64) -> Result<f64> {
        let vals = self.owned_node_values()?;
        let d = self.mesh.dim;
        let mut m = 0.0f64;
        for (n, v) in vals.iter().enumerate() {
            m = m.max((v - exact(&self.x_new[n * d..(n + 1) * d])).abs());
        }
        let mut g = 0.0f64;
        self.comm.all_reduce_into(&m, &mut g, SystemOperation::max());
        Ok(g)
    }

    /// Owned node coordinates of the current configuration.
    pub fn owned_coords(&self) -> &[f64] {
        &self.x_new[..self.mesh.n_owned_nodes * self.mesh.dim]
    }

    pub fn mesh_moves(&self) -> bool {
        self.motion.is_some() || self.external
    }

    /// The next step's node positions and velocities (all local nodes,
    /// node-major), from the flow solver; the grid velocity is the position
    /// change over the step.
    pub fn set_flow(&mut self, x: &[f64], u: &[f64]) {
        let dt = self.dt.expect("coupled transport is transient");
        self.x_old = std::mem::replace(&mut self.x_new, x.to_vec());
        self.u_old = std::mem::replace(&mut self.u_new, u.to_vec());
        for k in 0..x.len() {
            self.ug[k] = (self.x_new[k] - self.x_old[k]) / dt;
        }
    }

    /// Φ (and Φⁿ) from values at the owned nodes, e.g. a warm start; the
    /// Dirichlet values at `t` are imposed.
    pub fn set_owned_node_values(&mut self, values: &[f64], t: f64) -> Result<()> {
        self.write_owned_node_values(values)?;
        let dv = self.dirichlet_values(t)?;
        self.impose(&dv)?;
        self.phi.update_ghosts()?;
        self.phi.read_local_into(&mut self.phi_old)?;
        Ok(())
    }

    /// Φ at the owned nodes (ghosts not updated).
    fn write_owned_node_values(&mut self, values: &[f64]) -> Result<()> {
        let field = self.field().clone();
        let start = self.layout.rank_start;
        let n_owned = self.mesh.n_owned_nodes;
        self.phi.vector_mut().write(|v| {
            for n in 0..n_owned {
                if field.node_dof[n] >= 0 {
                    v[field.node_dof[n] as usize - start] = values[n];
                }
            }
        })?;
        Ok(())
    }

    /// The Jacobian of the last step's problem at the current Φ against
    /// central differences of its residual (tiny meshes only).
    pub fn jacobian_blocks(
        &mut self,
        case: &crate::case::Case,
        t_new: f64,
    ) -> Result<Vec<crate::petsc::jacobian_check::BlockError>> {
        let blocks = super::owned_blocks(self.mesh, &self.layout, &["substrate"], |_, _| 0);
        let perturb = super::jacobian_perturbation(case, &blocks.names)?;
        let dv = self.dirichlet_values(t_new)?;
        let start = self.layout.rank_start;
        let constrained: Vec<f64> =
            dv.read(|v| self.dirichlet_rows.iter().map(|&r| v[r as usize - start]).collect())?;
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.phi.vector())?;
        // The explicit part of the θ-scheme shifts the residual only.
        let r_old = vec![0.0; self.layout.n_local()];
        let t = t_new - self.dt.unwrap_or(0.0);
        let comm = self.comm;
        let mut j = self.jac.alias();
        let mut problem = StepProblem {
            tr: self,
            r_old: &r_old,
            constrained,
            t,
            t_new,
            last: None,
            first_jacobian: false,
        };
        crate::petsc::jacobian_check::check_blocks(comm, &mut problem, &x, &mut j, &blocks, perturb)
            .map_err(Error::runtime)
    }

    /// What a checkpoint keeps of this solver besides Φ (from
    /// [`Transport::owned_node_values`]): the residual scale of its Newton
    /// test and the counters of its summary.
    pub fn hidden_state(&self) -> [f64; 3] {
        [
            self.residual_scale,
            self.min_jacobian,
            self.timings.jacobian_assemblies as f64,
        ]
    }

    /// Continue at time `t` from the owned node values `values` and the
    /// [`Transport::hidden_state`] `hidden` of a checkpoint, as if the steps
    /// before had just been taken (no boundary data imposed anew).
    pub fn resume(&mut self, values: &[f64], t: f64, hidden: [f64; 3]) -> Result<()> {
        self.write_owned_node_values(values)?;
        self.phi.update_ghosts()?;
        self.phi.read_local_into(&mut self.phi_old)?;
        if !self.external {
            // The kinematics at t, where the next step starts.
            self.set_kinematics(t, None);
        }
        [self.residual_scale, self.min_jacobian] = [hidden[0], hidden[1]];
        self.timings.jacobian_assemblies = hidden[2] as usize;
        Ok(())
    }

    /// Global min, max and integral of Φ.
    pub fn statistics(&self) -> Result<(f64, f64, f64)> {
        let vals = self.owned_node_values()?;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &v in &vals {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        let local = self.local_values()?;
        let integral = by_dim!(self.mesh.dim, integrate_local(self, &self.x_new, &local, None));
        let (mut glo, mut ghi, mut gint) = (0.0f64, 0.0f64, 0.0f64);
        self.comm.all_reduce_into(&lo, &mut glo, SystemOperation::min());
        self.comm.all_reduce_into(&hi, &mut ghi, SystemOperation::max());
        self.comm.all_reduce_into(&integral, &mut gint, SystemOperation::sum());
        Ok((glo, ghi, gint))
    }

    /// L2 and H1-seminorm errors against `exact` at time `t` (current configuration).
    pub fn errors(&self, exact: &Expr, t: f64) -> Result<Errors> {
        let grads: Vec<Expr> = (0..self.mesh.dim)
            .map(|d| exact.derivative(d))
            .collect::<std::result::Result<_, _>>()?;
        let local = self.local_values()?;
        let (l2, h1) = by_dim!(self.mesh.dim, error_integrals(self, &local, exact, &grads, t));
        let (mut gl2, mut gh1) = (0.0f64, 0.0f64);
        self.comm.all_reduce_into(&l2, &mut gl2, SystemOperation::sum());
        self.comm.all_reduce_into(&h1, &mut gh1, SystemOperation::sum());
        Ok(Errors {
            l2: gl2.sqrt(),
            h1: gh1.sqrt(),
        })
    }

    pub fn ksp_description(&self) -> Result<String> {
        Ok(self.snes.as_ref().expect("the transport's SNES").description()?)
    }
}

fn info_step(r: &TransportStep) {
    crate::log::debug(&format!(
        "transport step: {} Newton, {} KSP its, balance sum {:.3e} (largest term {:.3e})",
        r.solve.newton_iterations,
        r.solve.ksp_total(),
        r.balance.sum(),
        r.balance.largest_term()
    ));
}

/// Element data of cell `c` gathered from local arrays.
#[allow(clippy::too_many_arguments)]
#[inline]
fn gather<const D: usize, const N: usize>(
    mesh: &LocalMesh,
    field: &FieldDofs,
    c: usize,
    xs: &[f64],
    phi_local: &[f64],
    u: &[f64],
    ug: &[f64],
    pos: &mut [Int],
    x: &mut [f64],
    phi: &mut [f64; N],
    ue: &mut [[f64; D]; N],
    uge: &mut [[f64; D]; N],
) {
    cell_local_into(mesh, field, c, pos);
    // Without flow or mesh motion the velocity arrays stay zero.
    let kinematics = !u.is_empty();
    for (a, &n) in mesh.cell(c).iter().enumerate() {
        for i in 0..D {
            x[a * D + i] = xs[n * D + i];
            if kinematics {
                ue[a][i] = u[n * D + i];
                uge[a][i] = ug[n * D + i];
            }
        }
        phi[a] = phi_local[pos[a] as usize];
    }
}

/// Explicit residual (local vector) and old-level balance integrals.
fn assemble_explicit<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    t_old: f64,
    only: Option<Form>,
) -> Result<(Vec<f64>, [f64; 4])> {
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let field = s.field();
    let theta = s.theta;
    let mut r = vec![0.0; s.layout.n_local()];
    let mut pos = vec![0 as Int; N];
    let mut x = vec![0.0; N * D];
    let (mut phi, mut ue, mut uge) = ([0.0; N], [[0.0; D]; N], [[0.0; D]; N]);
    let mut re = [0.0; N];
    let mut ints = [0.0; 4];
    for c in 0..mesh.n_cells() {
        let model = &s.regions[mesh.cell_region[c] as usize];
        if only.is_some_and(|f| f != model.form) {
            continue;
        }
        gather(
            mesh,
            field,
            c,
            &s.x_eval,
            &s.phi_old,
            s.kin(&s.u_old),
            s.kin(&s.ug),
            &mut pos,
            &mut x,
            &mut phi,
            &mut ue,
            &mut uge,
        );
        let st = kernels::CellState {
            x: &x,
            phi: &phi,
            u: &ue,
            ug: &uge,
        };
        let src = |p: &[f64]| model.source.eval(p, t_old);
        let ci = kernels::cell_explicit(&e, &st, model, &src, theta, &mut re);
        for a in 0..N {
            r[pos[a] as usize] += re[a];
        }
        ints[0] += ci.reaction;
        ints[1] += ci.source;
        ints[2] += ci.convection;
        ints[3] += ci.dilatation;
    }
    if only.is_none() {
        natural_terms::<D, NF>(s, &face, &s.x_eval, &s.phi_old, t_old, 1.0 - theta, &mut r, None);
    }
    Ok((r, ints))
}

/// Natural-condition contributions (scaled by `weight`) into the local
/// residual `r`, and their Jacobian into `jac` (CSR values) when given.
#[allow(clippy::too_many_arguments)]
fn natural_terms<const D: usize, const NF: usize>(
    s: &Transport,
    face: &FaceQ1<D, NF>,
    xs: &[f64],
    phi_local: &[f64],
    t: f64,
    weight: f64,
    r: &mut [f64],
    mut jac: Option<&mut [f64]>,
) -> Vec<f64> {
    let mesh = s.mesh;
    let field = s.field();
    let mut inflow = vec![0.0; s.bcs.len()];
    let mut xf = vec![0.0; NF * D];
    let mut kf = vec![0.0; NF * NF];
    let mut lf = vec![0.0; NF];
    for f in 0..mesh.n_faces() {
        for (bi, b) in s.bcs.iter().enumerate() {
            let alpha = match b.kind {
                BcKind::Dirichlet => continue,
                BcKind::Neumann => 0.0,
                BcKind::Robin(a) => a,
            };
            if !b.tags.contains(&mesh.face_tag[f]) {
                continue;
            }
            for (a, &n) in mesh.face(f).iter().enumerate() {
                xf[a * D..(a + 1) * D].copy_from_slice(&xs[n * D..(n + 1) * D]);
            }
            let scale = if alpha > 0.0 { alpha } else { 1.0 };
            let h = kernels::face_terms(
                face,
                &xf,
                alpha,
                |p| scale * b.value.eval(&p[..D], t),
                Some(&mut kf[..]),
                &mut lf,
            );
            let nodes = mesh.face(f);
            let mut robin_total = 0.0;
            for (a, &na) in nodes.iter().enumerate() {
                let pa = field.node_local[na] as usize;
                // −∫ h N_a, plus Robin α ∫ Φ N_a.
                let mut robin = 0.0;
                for (bb, &nb) in nodes.iter().enumerate() {
                    robin += kf[a * NF + bb] * phi_local[field.node_local[nb] as usize];
                }
                robin_total += robin;
                r[pa] += weight * (robin - lf[a]);
            }
            // Inflow through this face: ∫ h − α ∫ Φ (Robin), ∫ h (Neumann).
            inflow[bi] += h - robin_total;
            if let Some(j) = jac.as_deref_mut() {
                if alpha > 0.0 {
                    let scaled: Vec<f64> = kf.iter().map(|v| v * weight).collect();
                    s.pattern.add_block(nodes, &scaled, j);
                }
            }
        }
    }
    inflow
}

/// ∫_Γ N_a over this rank's faces with tag `tag`: (global dofs, values).
fn face_areas<const D: usize, const N: usize, const NF: usize>(s: &Transport, tag: u32) -> (Vec<Int>, Vec<f64>) {
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let field = s.field();
    let mut xf = vec![0.0; NF * D];
    let mut kf = vec![0.0; NF * NF];
    let mut lf = vec![0.0; NF];
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    for f in 0..mesh.n_faces() {
        if mesh.face_tag[f] != tag {
            continue;
        }
        for (a, &n) in mesh.face(f).iter().enumerate() {
            xf[a * D..(a + 1) * D].copy_from_slice(&s.x_new[n * D..(n + 1) * D]);
        }
        kernels::face_terms(&face, &xf, 0.0, |_| 1.0, Some(&mut kf[..]), &mut lf);
        for (a, &n) in mesh.face(f).iter().enumerate() {
            idx.push(field.node_dof[n]);
            val.push(lf[a]);
        }
    }
    (idx, val)
}

type Implicit = (Vec<f64>, Option<Vec<f64>>, [f64; 4], f64);

/// Full residual (local vector: implicit + `r_old`), Jacobian values (CSR
/// image), new-level balance integrals and the smallest cell Jacobian.
#[allow(clippy::too_many_arguments)]
/// `RES`: compute the residual (else only the Jacobian, which the
/// compiler then assembles without any residual work).
fn assemble_implicit<const D: usize, const N: usize, const NF: usize, const RES: bool>(
    s: &Transport,
    phi_local: &[f64],
    r_old: &[f64],
    t_old: f64,
    t_new: f64,
    with_jacobian: bool,
    only: Option<Form>,
) -> Implicit {
    let with_residual = RES;
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let field = s.field();
    let mut r = if with_residual {
        r_old.to_vec()
    } else {
        vec![0.0; s.layout.n_local()]
    };
    let mut jv = if with_jacobian {
        vec![0.0; s.pattern.n_values()]
    } else {
        Vec::new()
    };
    let mut pos = vec![0 as Int; N];
    let mut x = vec![0.0; N * D];
    let (mut phi, mut phio, mut ue, mut uge) = ([0.0; N], [0.0; N], [[0.0; D]; N], [[0.0; D]; N]);
    let mut re = [0.0; N];
    let mut je = vec![0.0; N * N];
    let mut ints = [0.0; 4];
    let mut min_det = f64::INFINITY;
    for c in 0..mesh.n_cells() {
        let model = &s.regions[mesh.cell_region[c] as usize];
        if only.is_some_and(|f| f != model.form) {
            continue;
        }
        gather(
            mesh,
            field,
            c,
            &s.x_eval,
            phi_local,
            s.kin(&s.u_new),
            s.kin(&s.ug),
            &mut pos,
            &mut x,
            &mut phi,
            &mut ue,
            &mut uge,
        );
        if RES {
            for a in 0..N {
                phio[a] = s.phi_old[pos[a] as usize];
            }
        }
        let st = kernels::CellState {
            x: &x,
            phi: &phi,
            u: &ue,
            ug: &uge,
        };
        let src_new = |p: &[f64]| model.source.eval(p, t_new);
        let src_old = |p: &[f64]| model.source.eval(p, t_old);
        let (ci, det) = kernels::cell_implicit(
            &e,
            &st,
            &phio,
            model,
            &src_new,
            &src_old,
            s.dt,
            s.theta,
            s.supg,
            with_residual.then_some(&mut re),
            with_jacobian.then_some(&mut je[..]),
        );
        min_det = min_det.min(det);
        if with_residual {
            for a in 0..N {
                r[pos[a] as usize] += re[a];
            }
        }
        if with_jacobian {
            s.pattern.add_cell(mesh, c, &je, &mut jv);
        }
        ints[0] += ci.reaction;
        ints[1] += ci.source;
        ints[2] += ci.convection;
        ints[3] += ci.dilatation;
    }
    let theta = if s.dt.is_some() { s.theta } else { 1.0 };
    if only.is_none() {
        natural_terms::<D, NF>(
            s,
            &face,
            &s.x_eval,
            phi_local,
            t_new,
            theta,
            &mut r,
            with_jacobian.then_some(&mut jv[..]),
        );
    }
    (r, with_jacobian.then_some(jv), ints, min_det)
}

/// ∫ (Neumann/Robin inflow) per boundary condition on this rank's faces for
/// configuration `xs`.
fn natural_flux<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    xs: &[f64],
    phi_local: &[f64],
    t: f64,
) -> Vec<f64> {
    let face = FaceQ1::<D, NF>::new(2);
    let mut scratch = vec![0.0; s.layout.n_local()];
    natural_terms::<D, NF>(s, &face, xs, phi_local, t, 0.0, &mut scratch, None)
}

/// ∫ Σ N_a v_a over owned cells (optionally one region) for a local vector `v`.
fn integrate_local<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    xs: &[f64],
    v: &[f64],
    region: Option<u32>,
) -> f64 {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let field = s.field();
    let mut pos = vec![0 as Int; N];
    let mut x = vec![0.0; N * D];
    let mut ve = [0.0; N];
    let mut total = 0.0;
    for c in 0..mesh.n_cells() {
        if region.is_some_and(|r| r != mesh.cell_region[c]) {
            continue;
        }
        cell_local_into(mesh, field, c, &mut pos);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            x[a * D..(a + 1) * D].copy_from_slice(&xs[n * D..(n + 1) * D]);
            ve[a] = v[pos[a] as usize];
        }
        total += kernels::cell_mass_times(&e, &x, &ve);
    }
    total
}

fn error_integrals<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    local: &[f64],
    exact: &Expr,
    grads: &[Expr],
    t: f64,
) -> (f64, f64) {
    let e = Q1::<D, N>::new(4);
    let mesh = s.mesh;
    let field = s.field();
    let mut x = vec![0.0; N * D];
    let mut pos = vec![0 as Int; N];
    let mut g = [[0.0; D]; N];
    let (mut l2, mut h1) = (0.0, 0.0);
    for c in 0..mesh.n_cells() {
        cell_local_into(mesh, field, c, &mut pos);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            x[a * D..(a + 1) * D].copy_from_slice(&s.x_new[n * D..(n + 1) * D]);
        }
        for q in 0..e.rule.len() {
            let det = e.gradients(q, &x, &mut g);
            let w = det * e.rule.weights[q];
            let p = e.position(q, &x);
            let mut uh = 0.0;
            let mut guh = [0.0; D];
            for a in 0..N {
                let ua = local[pos[a] as usize];
                uh += e.values[q][a] * ua;
                for i in 0..D {
                    guh[i] += g[a][i] * ua;
                }
            }
            let du = uh - exact.eval(&p[..D], t);
            l2 += w * du * du;
            for i in 0..D {
                let dg = guh[i] - grads[i].eval(&p[..D], t);
                h1 += w * dg * dg;
            }
        }
    }
    (l2, h1)
}
