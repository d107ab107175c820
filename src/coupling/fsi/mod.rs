//! Monolithic ALE fluid–structure interaction (paper eqs. 1–13), steady
//! here (the transient version builds on the same assembly).
//!
//! Formulation (see docs/fsi.md): one conforming mesh with a fluid and a
//! structure region and three node-based fields,
//! - `displacement` d on every node: the structure displacement in Ω_S and
//!   the ALE mesh displacement in Ω_F, one field, so d_G = d_S on Γ holds
//!   exactly (eq. 7/12);
//! - `velocity` u and `pressure` p on the fluid nodes.
//!
//! Rows: structure equations on the d rows of structure nodes, to which the
//! fluid momentum rows of the interface nodes are added (tractions balance
//! weakly, eq. 11, because the test functions are continuous across Γ);
//! pseudo-elastic mesh equations on the d rows of the other fluid nodes;
//! on Γ the velocity rows become the kinematic condition u = ḋ_S (eq. 13;
//! zero in a steady state). Newton with the exact Jacobian, including the
//! derivative of the fluid equations with respect to the mesh displacement
//! (automatic differentiation through the fluid kernel's geometry).
//! Linear solves under `-fsi_` (MUMPS LU by default for now).

mod newton;

use crate::case::{AleModel, BoundaryField, BoundaryKind, FsiSolver, LoadedCase, ViscousForm};
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::dual::{Dual, Scalar};
use crate::fem::sparsity::preallocate;
use crate::fem::{DofLayout, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{GhostedVector, Int, Ksp, Matrix, Options, Snes, Tolerances, Vector};
use crate::physics::fluid::kernels::{self as fluid_kernels, CellData, Coefficients, MAX_POINTS};
use crate::physics::fluid::pcd::{split_layout, Pcd, PcdSetup, PcdState};
use crate::physics::materials::{lame, Law};
pub use crate::physics::StepReport;
use crate::physics::{ale, solid};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::cell::RefCell;
use std::rc::Rc;
use std::time::Instant;

/// GMRES rather than preonly, so that a transient run can keep an LU
/// factorisation over several Newton iterations and time steps (it then
/// preconditions the current Jacobian; see `fsi.lu_reuse_iterations`). A
/// fresh factorisation converges in one iteration. Right preconditioning:
/// the tolerance applies to the true residual.
pub const DEFAULT_OPTIONS: &str = "-fsi_ksp_type gmres -fsi_ksp_pc_side right -fsi_ksp_gmres_restart 60 \
-fsi_ksp_max_it 60 -fsi_ksp_rtol 1e-10 -fsi_ksp_atol 1e-300 -fsi_pc_type lu -fsi_pc_factor_mat_solver_type mumps";

/// With a kept Jacobian (`fsi.jacobian_reuse_contraction`) the factorisation
/// is always that of the operator, so no Krylov iterations are needed.
pub const CHORD_OPTIONS: &str = "-fsi_ksp_type preonly";

/// The contraction that keeps the Jacobian: transient runs with "lu" and
/// factorisation reuse only (0: off).
fn chord_contraction(c: &crate::case::Case) -> f64 {
    if c.fsi.solver == FsiSolver::Lu && !c.time.steady && c.fsi.lu_reuse_iterations > 0 {
        c.fsi.jacobian_reuse_contraction
    } else {
        0.0
    }
}

/// Newton iterations to budget for after a fresh Jacobian, mid-step (FSI2
/// on H5 needs 3 to 5).
const ITERATIONS_AFTER_REFRESH: f64 = 6.0;

/// Whether kept-Jacobian iterations contracting |R| by `contraction` each
/// reach `target` from `norm` within `left` iterations, with
/// [`ITERATIONS_AFTER_REFRESH`] to spare for a fresh Jacobian if not.
pub(super) fn chord_keeps_pace(contraction: f64, norm: f64, target: f64, left: usize) -> bool {
    if norm <= target {
        return true;
    }
    if !(contraction > 0.0 && contraction < 1.0) {
        return false;
    }
    let needed = (target / norm).ln() / contraction.ln();
    needed <= left as f64 - ITERATIONS_AFTER_REFRESH
}

/// The iterative solver (a preset: put these in `[solver] options` or on
/// the command line): FGMRES with a block Gauss–Seidel preconditioner over
/// displacement (BoomerAMG) and fluid (a Schur-complement split of velocity
/// and pressure: BoomerAMG on the velocity block, the fluid solver's PCD
/// preconditioner on the Schur complement, inner options `-fsi_pcd_`),
/// each block solved by GMRES to 1e-6. BoomerAMG on both blocks with HMIS
/// coarsening and ext+i interpolation, in 3D also one level of aggressive
/// coarsening ([`FIELDSPLIT_OPTIONS_3D`]). Accurate blocks keep the outer
/// iterations at 5 per Newton step from FSI1 H16 to H2; at 1e-2 they grew
/// from 15 to 41 (the inner solves then stop on a preconditioned residual
/// that says little about the error).
pub const FIELDSPLIT_OPTIONS: &str = "-fsi_ksp_type fgmres -fsi_ksp_gmres_restart 200 -fsi_ksp_rtol 1e-8 \
-fsi_ksp_atol 1e-300 -fsi_ksp_max_it 2000 -fsi_pc_type fieldsplit -fsi_pc_fieldsplit_type multiplicative \
-fsi_fieldsplit_displacement_ksp_type gmres -fsi_fieldsplit_displacement_ksp_rtol 1e-6 \
-fsi_fieldsplit_displacement_ksp_max_it 500 -fsi_fieldsplit_displacement_pc_type hypre \
-fsi_fieldsplit_displacement_pc_hypre_boomeramg_coarsen_type HMIS \
-fsi_fieldsplit_displacement_pc_hypre_boomeramg_interp_type ext+i \
-fsi_fieldsplit_displacement_pc_hypre_boomeramg_strong_threshold 0.5 \
-fsi_fieldsplit_fluid_ksp_type gmres -fsi_fieldsplit_fluid_ksp_rtol 1e-6 -fsi_fieldsplit_fluid_ksp_max_it 500 \
-fsi_fieldsplit_fluid_ksp_gmres_restart 100 -fsi_fieldsplit_fluid_ksp_gmres_cgs_refinement_type refine_ifneeded \
-fsi_fieldsplit_fluid_pc_type fieldsplit \
-fsi_fieldsplit_fluid_pc_fieldsplit_type schur -fsi_fieldsplit_fluid_pc_fieldsplit_schur_fact_type upper \
-fsi_fieldsplit_fluid_pc_fieldsplit_schur_precondition a11 \
-fsi_fieldsplit_fluid_fieldsplit_velocity_ksp_type preonly -fsi_fieldsplit_fluid_fieldsplit_velocity_pc_type hypre \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_coarsen_type HMIS \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_interp_type ext+i \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_strong_threshold 0.5 \
-fsi_fieldsplit_fluid_fieldsplit_pressure_ksp_type preonly -fsi_fieldsplit_fluid_fieldsplit_pressure_pc_type shell \
-fsi_pcd_laplace_ksp_type preonly -fsi_pcd_laplace_pc_type hypre \
-fsi_pcd_laplace_pc_hypre_boomeramg_coarsen_type HMIS -fsi_pcd_laplace_pc_hypre_boomeramg_interp_type ext+i \
-fsi_pcd_laplace_pc_hypre_boomeramg_strong_threshold 0.5 -fsi_pcd_mass_ksp_type preonly -fsi_pcd_mass_pc_type hypre";

/// Added to [`FIELDSPLIT_OPTIONS`] on 3D meshes: aggressive coarsening,
/// which cuts the cost of the 27-point vector stencils' V-cycles (3D FSI
/// block, 1.4e5 unknowns, 1 rank: 62 s per step instead of 101 s; MUMPS
/// LU 65 s). In 2D (FSI1 H4, H2) it gained nothing measurable.
pub const FIELDSPLIT_OPTIONS_3D: &str = "-fsi_fieldsplit_displacement_pc_hypre_boomeramg_agg_nl 1 \
-fsi_fieldsplit_displacement_pc_hypre_boomeramg_P_max 4 \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_agg_nl 1 \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_P_max 4";

/// Field indices in the layout.
const DISPLACEMENT: usize = 0;
const VELOCITY: usize = 1;
const PRESSURE: usize = 2;

struct VelocityBc {
    tags: Vec<u32>,
    values: Vec<Expr>,
}

/// Fluid stresses on the interface at the owned nodes (see
/// [`Fsi::interface_stress`]); zero off Γ.
pub struct InterfaceStress {
    pub traction: Vec<f64>,
    pub normal_stress: Vec<f64>,
    pub shear_stress: Vec<f64>,
    pub on: Vec<bool>,
    /// Over all ranks: largest |σ|, largest τ, the interface area.
    pub max_abs_normal: f64,
    pub max_shear: f64,
    pub area: f64,
    /// Over all ranks: Σ_a t_a A_a, the fluid force on the interface.
    pub force: Vec<f64>,
}

/// Which rows the assembly fills.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum Rows {
    /// The coupled system.
    Coupled,
    /// The fluid momentum rows only, at the velocity rows of every node
    /// (interface included): minus their sum over a boundary is the force.
    FluidForces,
}

pub struct Fsi<'m> {
    pub(super) mesh: &'m LocalMesh,
    pub(super) comm: &'m SimpleCommunicator,
    pub layout: DofLayout,
    is_fluid: Vec<bool>,
    density: Vec<f64>,
    viscosity: Vec<f64>,
    laws: Vec<Option<Law>>,
    laplacian: bool,
    /// Pseudo-elastic (λ, μ) per cell (with the stiffening factor), and
    /// whether the mesh is a Neo-Hooke pseudo-solid instead of linear.
    ale_lame: Vec<(f64, f64)>,
    ale_neo_hooke: bool,
    /// Per local node: belongs to a structure cell (on some rank).
    on_structure: Vec<bool>,
    velocity_bcs: Vec<VelocityBc>,
    /// Slip faces and the velocity component each holds at zero.
    slip_faces: Vec<(usize, usize)>,
    fixed_tags: Vec<u32>,
    /// The structure is held in place (a rigid body in the flow).
    rigid: bool,
    /// In an Option so that assembly can fill it while reading the solver.
    pub(super) jac: Option<Matrix>,
    /// Newton (SNES, prefix `-fsi_`) with its linear solver; taken out of
    /// the solver while it solves.
    snes: Option<Snes>,
    /// The linear solver has its operators, options and field splits.
    configured: bool,
    /// The largest |J x| on the free rows so far (see `fsi_newton`).
    pub(super) residual_scale: f64,
    /// The PCFIELDSPLIT splits are given to PETSc once.
    splits_defined: bool,
    /// With the fieldsplit preset: the PCD preconditioner of the fluid
    /// block's Schur complement (`fluid::pcd`).
    pcd: Option<Rc<RefCell<Pcd>>>,
    /// Do-nothing / traction boundaries of the fluid (for PCD).
    outflow_tags: Vec<u32>,
    pub state: GhostedVector,
    pub(super) dirichlet_rows: Vec<Int>,
    pub(super) newton_rtol: f64,
    pub(super) newton_max: usize,
    /// Keep the LU factorisation while the solves it preconditions take at
    /// most this many GMRES iterations (0: factor every Newton iteration).
    pub(super) lu_reuse_iterations: usize,
    /// Keep the Jacobian with its factorisation while Newton contracts |R|
    /// by at least this factor per iteration (0: never; see
    /// `fsi.jacobian_reuse_contraction`).
    pub(super) jacobian_reuse_contraction: f64,
    /// Anderson acceleration depth of the kept-Jacobian iterations.
    pub(super) anderson_depth: usize,
    /// The factorisation must be redone before the next solve (none yet, a
    /// slow last solve, a new Δt, a restored state).
    pub(super) refactor: bool,
    /// Δt the current factorisation was built with.
    pub(super) factored_dt: f64,
    /// What the Jacobian in the matrix was assembled at (iterate, old
    /// level, Δt), and what the factorisation in use was built from: a
    /// restart rebuilds the kept factorisation from these.
    pub(super) assembled_at: Option<JacobianInputs>,
    pub(super) factored_at: Option<JacobianInputs>,
    /// Transient runs: the time step and the old level.
    pub transient: Option<Transient>,
    pub time: f64,
}

/// The state a Jacobian was assembled at: the iterate, the old level and
/// Δt (local vectors in the layout; the old level is empty when steady).
#[derive(Debug, Clone, PartialEq)]
pub struct JacobianInputs {
    pub iterate: Vec<f64>,
    pub old: Vec<f64>,
    pub dt: f64,
}

/// Everything a transient FSI run carries from one step to the next (local
/// vectors in the layout): what a checkpoint holds to continue exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct FsiSnapshot {
    pub state: Vec<f64>,
    pub velocity: Vec<f64>,
    pub previous: Option<(Vec<f64>, f64)>,
    pub time: f64,
    pub refactor: bool,
    pub factored_dt: f64,
    /// The inputs of the kept factorisation (when one is kept).
    pub factored_at: Option<JacobianInputs>,
}

/// One-step-θ state: the old level (local vectors in the layout).
pub struct Transient {
    pub dt: f64,
    pub theta: f64,
    /// dⁿ, uⁿ, pⁿ.
    pub(super) old: Vec<f64>,
    /// Node velocity vⁿ of the displacement field (structure velocity; the
    /// grid velocity in the fluid), in the displacement slots.
    velocity: Vec<f64>,
    /// The level before (xⁿ⁻¹) and the step that led from it to xⁿ: the
    /// velocity and pressure predictor extrapolates from it.
    previous: Option<(Vec<f64>, f64)>,
}

macro_rules! by_dim {
    ($dim:expr, $f:ident ( $($arg:expr),* )) => {
        if $dim == 2 { $f::<2, 4, 20>($($arg),*) } else { $f::<3, 8, 56>($($arg),*) }
    };
}

impl<'m> Fsi<'m> {
    pub fn new(
        case: &LoadedCase,
        mesh: &'m LocalMesh,
        layout: DofLayout,
        comm: &'m SimpleCommunicator,
    ) -> Result<Self> {
        let c = &case.case;
        let dim = mesh.dim;
        let file = case.file();
        let (mut is_fluid, mut density, mut viscosity, mut laws) = (vec![], vec![], vec![], vec![]);
        for name in &mesh.regions {
            let m = &c.materials[name];
            let fluid = m.law.is_none();
            is_fluid.push(fluid);
            density.push(m.density);
            viscosity.push(m.viscosity);
            laws.push((!fluid).then(|| Law::of_material(m)));
        }
        let mut velocity_bcs = Vec::new();
        // Neumann boundaries (do-nothing outflow) need no term.
        // Growth cases also list the concentration's conditions.
        let flow_bcs = || {
            c.boundary
                .iter()
                .enumerate()
                .filter(|(_, b)| b.field != Some(BoundaryField::Concentration))
        };
        for (i, b) in flow_bcs().filter(|(_, b)| b.kind == BoundaryKind::Dirichlet) {
            let values = if b.values.is_empty() {
                vec![Expr::constant(0.0); dim]
            } else {
                b.values
                    .iter()
                    .enumerate()
                    .map(|(j, v)| {
                        case.expr(&format!("boundary[{i}].values[{j}]"), v)
                            .map_err(Error::input)
                    })
                    .collect::<Result<_>>()?
            };
            let tags = b.tags.iter().filter_map(|t| mesh.boundary_id(t)).collect();
            velocity_bcs.push(VelocityBc { tags, values });
        }
        let outflow_tags: Vec<u32> = flow_bcs()
            .filter(|(_, b)| b.kind == BoundaryKind::Neumann)
            .flat_map(|(_, b)| b.tags.iter().filter_map(|t| mesh.boundary_id(t)))
            .collect();
        let slip_tags: Vec<u32> = flow_bcs()
            .filter(|(_, b)| b.kind == BoundaryKind::Slip)
            .flat_map(|(_, b)| b.tags.iter().filter_map(|t| mesh.boundary_id(t)))
            .collect();
        let slip_faces = crate::physics::axis_aligned_faces(mesh, &slip_tags, &file)?;
        let mut fixed_tags = Vec::new();
        for t in &c.fsi.fixed {
            fixed_tags.push(mesh.boundary_id(t).ok_or_else(|| {
                Error::input(format!(
                    "{file}: fsi.fixed: the mesh has no boundary `{t}` (it has: {}); fix the tag",
                    mesh.boundaries.join(", ")
                ))
            })?);
        }
        Options::insert_defaults(&c.solver.options)?;
        if c.fsi.solver == FsiSolver::Fieldsplit && dim == 3 {
            Options::insert_defaults(FIELDSPLIT_OPTIONS_3D)?;
        }
        if chord_contraction(c) > 0.0 {
            // The kept Jacobian is always the factored one: one triangular
            // solve is the exact Newton-chord update.
            Options::insert_defaults(CHORD_OPTIONS)?;
        }
        Options::insert_defaults(if c.fsi.solver == FsiSolver::Fieldsplit {
            FIELDSPLIT_OPTIONS
        } else {
            DEFAULT_OPTIONS
        })?;
        let n = layout.n_owned;
        let pre = preallocate(mesh, &layout, |_, _, _| true);
        let jac = Matrix::aij(comm, n, n, &pre.diag, &pre.offdiag)?;
        // The problem's own line search (Anderson acceleration, halving on
        // inverted cells; see `fsi_newton`) unless the options name another.
        Options::insert_defaults("-fsi_snes_linesearch_type shell")?;
        let tolerances = Tolerances {
            rtol: c.solver.newton_rtol,
            atol: f64::MIN_POSITIVE,
            max_it: c.solver.newton_max_iterations,
        };
        let mut snes = Snes::new(comm, "fsi_", n, tolerances)?;
        snes.set_jacobian(&jac)?;
        // A kept factorisation that fails as a preconditioner is refactored
        // by the next iteration, not the end of the solve.
        snes.set_max_linear_solve_failures(c.solver.newton_max_iterations)?;
        snes.set_from_options()?;
        let state = GhostedVector::new(comm, n, &layout.ghosts)?;
        let ale_lame = ale_coefficients(mesh, comm, &is_fluid, c.ale.poisson, c.ale.stiffening);
        let mut f = Fsi {
            mesh,
            comm,
            layout,
            is_fluid,
            density,
            viscosity,
            laws,
            laplacian: c.fluid.viscous_form == ViscousForm::Laplacian,
            ale_lame,
            ale_neo_hooke: c.ale.model == AleModel::NeoHooke,
            on_structure: Vec::new(),
            velocity_bcs,
            slip_faces,
            fixed_tags,
            rigid: c.growth.as_ref().is_some_and(|g| g.rigid),
            jac: Some(jac),
            snes: Some(snes),
            configured: false,
            residual_scale: 0.0,
            splits_defined: false,
            pcd: None,
            outflow_tags,
            state,
            dirichlet_rows: Vec::new(),
            newton_rtol: c.solver.newton_rtol,
            newton_max: c.solver.newton_max_iterations,
            lu_reuse_iterations: if c.fsi.solver == FsiSolver::Lu && !c.time.steady {
                c.fsi.lu_reuse_iterations
            } else {
                0
            },
            jacobian_reuse_contraction: chord_contraction(c),
            anderson_depth: c.fsi.anderson_depth,
            refactor: true,
            factored_dt: 0.0,
            assembled_at: None,
            factored_at: None,
            transient: None,
            time: 0.0,
        };
        f.on_structure = f.structure_nodes()?;
        if !c.time.steady {
            f.transient = Some(Transient {
                dt: c.time.dt,
                theta: c.time.theta,
                old: vec![0.0; f.layout.n_local()],
                velocity: vec![0.0; f.layout.n_local()],
                previous: None,
            });
        }
        let (idx, _) = f.dirichlet_entries(0.0);
        f.dirichlet_rows = crate::physics::owned_rows_among(comm, &f.layout, &idx)?;
        Ok(f)
    }

    /// Marks every local node that belongs to a structure cell of any rank.
    fn structure_nodes(&self) -> Result<Vec<bool>> {
        let disp = &self.layout.fields[DISPLACEMENT];
        let mut marker = GhostedVector::new(self.comm, self.layout.n_owned, &self.layout.ghosts)?;
        marker.vector_mut().set_all(0.0)?;
        let mut idx = Vec::new();
        for c in 0..self.mesh.n_cells() {
            if !self.is_fluid[self.mesh.cell_region[c] as usize] {
                idx.extend(self.mesh.cell(c).iter().map(|&n| disp.node_dof[n]));
            }
        }
        let ones = vec![1.0; idx.len()];
        marker.vector_mut().add_values(&idx, &ones)?;
        marker.vector_mut().assemble()?;
        marker.update_ghosts()?;
        let mut local = Vec::new();
        marker.read_local_into(&mut local)?;
        Ok((0..self.mesh.n_nodes())
            .map(|n| local[disp.node_local[n] as usize] > 0.0)
            .collect())
    }

    /// (global dofs, values) of all constraints: fluid velocity on its
    /// boundaries and u = 0 on Γ (steady), d = 0 on the fixed boundaries.
    pub(super) fn dirichlet_entries(&self, t: f64) -> (Vec<Int>, Vec<f64>) {
        let d = self.mesh.dim;
        let (disp, vel) = (&self.layout.fields[DISPLACEMENT], &self.layout.fields[VELOCITY]);
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        // Steady: u = 0 on Γ; transient: the kinematic rows of the assembly.
        for n in (0..self.mesh.n_nodes()).filter(|_| self.transient.is_none()) {
            if self.on_structure[n] && vel.node_dof[n] >= 0 {
                for i in 0..d {
                    idx.push(vel.node_dof[n] + i as Int);
                    val.push(0.0);
                }
            }
        }
        // Slip first, so that a prescribed velocity wins at corners. Nodes
        // of the structure take its velocity (no slip on Γ), not these. The
        // mesh (and a structure on a symmetry face) keeps its normal
        // displacement zero there.
        for &(f, axis) in &self.slip_faces {
            for &n in self.mesh.face(f) {
                if vel.node_dof[n] >= 0 && !self.on_structure[n] {
                    idx.push(vel.node_dof[n] + axis as Int);
                    val.push(0.0);
                }
                idx.push(disp.node_dof[n] + axis as Int);
                val.push(0.0);
            }
        }
        // A rigid structure: no displacement anywhere on it.
        for n in (0..self.mesh.n_nodes()).filter(|&n| self.rigid && self.on_structure[n]) {
            for i in 0..d {
                idx.push(disp.node_dof[n] + i as Int);
                val.push(0.0);
            }
        }
        for f in 0..self.mesh.n_faces() {
            let tag = self.mesh.face_tag[f];
            for b in self.velocity_bcs.iter().filter(|b| b.tags.contains(&tag)) {
                for &n in self.mesh.face(f) {
                    if vel.node_dof[n] < 0 || (self.on_structure[n] && self.transient.is_some()) {
                        continue;
                    }
                    for i in 0..d {
                        idx.push(vel.node_dof[n] + i as Int);
                        val.push(b.values[i].eval(self.mesh.node(n), t));
                    }
                }
            }
            if self.fixed_tags.contains(&tag) {
                for &n in self.mesh.face(f) {
                    for i in 0..d {
                        idx.push(disp.node_dof[n] + i as Int);
                        val.push(0.0);
                    }
                }
            }
        }
        (idx, val)
    }

    /// The next Newton iteration assembles and factors a fresh Jacobian.
    /// The growth loop asks for this at every fast step: a kept Jacobian is
    /// not in a checkpoint, so a run restarted between two steps then takes
    /// the same Newton iterations as the uninterrupted one.
    pub fn renew_jacobian(&mut self) {
        self.refactor = true;
    }

    /// Newton on the steady coupled problem from the current state.
    pub fn solve_steady(&mut self) -> Result<StepReport> {
        self.newton(0.0)
    }

    /// Advance one time step (one Newton loop on all fields).
    pub fn step(&mut self) -> Result<StepReport> {
        let tr = self.transient.as_mut().expect("a transient FSI run");
        self.state.read_local_into(&mut tr.old)?;
        let t_new = self.time + tr.dt;
        // Predictor d = dⁿ + Δt vⁿ, so that the first Newton update starts
        // from a moved mesh close to the new one; velocity and pressure
        // extrapolated linearly from the last two levels, which saves about
        // one Newton iteration per step.
        {
            let f = &self.layout.fields;
            let (start, d) = (self.layout.rank_start, self.mesh.dim);
            let (old, velocity, dt) = (&tr.old, &tr.velocity, tr.dt);
            let previous = tr.previous.as_ref();
            let mesh = self.mesh;
            self.state.vector_mut().write(|v| {
                for n in 0..mesh.n_owned_nodes {
                    let disp = &f[DISPLACEMENT];
                    for i in 0..d {
                        let k = disp.node_local[n] as usize + i;
                        v[disp.node_dof[n] as usize - start + i] = old[k] + dt * velocity[k];
                    }
                    let Some((before, dt_before)) = previous else { continue };
                    for field in [&f[VELOCITY], &f[PRESSURE]] {
                        if field.node_dof[n] < 0 {
                            continue;
                        }
                        for i in 0..field.ncomp {
                            let k = field.node_local[n] as usize + i;
                            v[field.node_dof[n] as usize - start + i] = old[k] + dt / dt_before * (old[k] - before[k]);
                        }
                    }
                }
            })?;
            self.state.update_ghosts()?;
            // Keep dⁿ when the prediction would invert a cell (large steps).
            let mut predicted = Vec::new();
            self.state.read_local_into(&mut predicted)?;
            if self.min_cell_jacobian(&predicted) <= 0.0 {
                let tr = self.transient.as_ref().expect("a transient FSI run");
                let old = tr.old.clone();
                let disp = &self.layout.fields[DISPLACEMENT];
                let (start, d) = (self.layout.rank_start, self.mesh.dim);
                let mesh = self.mesh;
                self.state.vector_mut().write(|v| {
                    for n in 0..mesh.n_owned_nodes {
                        for i in 0..d {
                            v[disp.node_dof[n] as usize - start + i] = old[disp.node_local[n] as usize + i];
                        }
                    }
                })?;
                self.state.update_ghosts()?;
            }
        }
        let report = self.newton(t_new)?;
        // vⁿ⁺¹ = (d − dⁿ)/(θΔt) − (1 − θ)/θ vⁿ on the displacement slots.
        let mut now = Vec::new();
        self.state.read_local_into(&mut now)?;
        let tr = self.transient.as_mut().expect("a transient FSI run");
        let disp = &self.layout.fields[DISPLACEMENT];
        let d = self.mesh.dim;
        for n in 0..self.mesh.n_nodes() {
            for i in 0..d {
                let k = disp.node_local[n] as usize + i;
                tr.velocity[k] =
                    (now[k] - tr.old[k]) / (tr.theta * tr.dt) - (1.0 - tr.theta) / tr.theta * tr.velocity[k];
            }
        }
        tr.previous = Some((tr.old.clone(), tr.dt));
        self.time = t_new;
        Ok(report)
    }

    /// With `-fsi_pc_type fieldsplit`: the splits "displacement" (structure
    /// and fluid mesh) and "fluid" (velocity and pressure), and inside the
    /// fluid split, if it is a field split itself, "velocity" and
    /// "pressure" (see `FIELDSPLIT_OPTIONS`).
    fn define_splits(&mut self, ksp: &mut Ksp) -> Result<()> {
        if self.splits_defined || !ksp.uses_fieldsplit()? {
            return Ok(());
        }
        let d = self.mesh.dim;
        let f = &self.layout.fields;
        let disp = f[DISPLACEMENT].owned_indices();
        let mut fluid = f[VELOCITY].owned_indices();
        fluid.extend(f[PRESSURE].owned_indices());
        let (nv, np) = (f[VELOCITY].owned_len, f[PRESSURE].owned_len);
        ksp.field_split("displacement", &disp, self.comm, d)?;
        ksp.field_split("fluid", &fluid, self.comm, 1)?;
        // The fluid split's rows: this rank's velocity then pressure rows,
        // after those of the lower ranks.
        let size = self.comm.size() as usize;
        let mut counts = vec![0u64; size];
        self.comm.all_gather_into(&(fluid.len() as u64), &mut counts[..]);
        let offset: u64 = counts[..self.comm.rank() as usize].iter().sum();
        let vel: Vec<Int> = (0..nv).map(|i| (offset as usize + i) as Int).collect();
        let pres: Vec<Int> = (0..np).map(|i| (offset as usize + nv + i) as Int).collect();
        let nested = ksp.nested_field_split(1, &[("velocity", &vel, d), ("pressure", &pres, 1)], self.comm)?;
        if nested && ksp.schur_shell_requested(&[1])? {
            let pressure = split_layout(self.mesh, &self.layout, PRESSURE, self.comm);
            let pattern = preallocate(self.mesh, &pressure, |_, _, _| true);
            let setup = PcdSetup {
                mesh: self.mesh,
                comm: self.comm,
                pressure: &pressure,
                pattern: &pattern,
                outflow_tags: self.outflow_tags.clone(),
                inflow_tags: self.velocity_bcs.iter().flat_map(|b| b.tags.iter().copied()).collect(),
                prefix: "fsi_pcd_",
            };
            let pcd = Rc::new(RefCell::new(Pcd::new(&setup)?));
            ksp.set_schur_shell(&[1], pcd.clone())?;
            self.pcd = Some(pcd);
        }
        self.splits_defined = true;
        Ok(())
    }

    /// One time step of the case's Δt that survives solver failures: when
    /// Newton or the linear solver fails (divergence, a non-finite residual,
    /// an inverted cell), the state is restored and the step is done in
    /// 1/`cut` sub-steps, recursively, down to `min_dt`; below that the
    /// error says which step failed, at which Δt, and the last residuals.
    pub fn step_recovering(&mut self, cut: f64, min_dt: f64) -> Result<StepReport> {
        let dt = self.transient.as_ref().expect("a transient FSI run").dt;
        let r = self.advance(dt, cut, min_dt);
        self.transient.as_mut().expect("a transient FSI run").dt = dt;
        r
    }

    fn advance(&mut self, dt: f64, cut: f64, min_dt: f64) -> Result<StepReport> {
        let mut saved = Vec::new();
        self.state.read_local_into(&mut saved)?;
        let (saved_velocity, saved_time) = (self.transient.as_ref().expect("transient").velocity.clone(), self.time);
        self.transient.as_mut().expect("transient").dt = dt;
        match self.step() {
            Ok(r) => Ok(r),
            Err(e) if e.1 == crate::error::ErrorKind::Runtime => {
                let sub = dt * cut;
                if sub < min_dt * (1.0 - 1e-12) {
                    return Err(Error::runtime(format!(
                        "fsi: the step from t = {saved_time:.6e} s fails even with Δt = {dt:.3e} s (time.min_dt = {min_dt:.3e} s): {}",
                        e.0
                    )));
                }
                crate::info!(
                    "fsi: the step from t = {saved_time:.6e} s with Δt = {dt:.3e} s failed ({}); cutting Δt to {sub:.3e} s",
                    e.0
                );
                // Back to the start of the step.
                let n = self.layout.n_owned;
                self.state.vector_mut().write(|v| v.copy_from_slice(&saved[..n]))?;
                self.state.update_ghosts()?;
                let tr = self.transient.as_mut().expect("transient");
                tr.velocity = saved_velocity;
                self.time = saved_time;
                let parts = (1.0 / cut).round().max(2.0) as usize;
                let mut report = StepReport::default();
                for _ in 0..parts {
                    let r = self.advance(dt / parts as f64, cut, min_dt)?;
                    report.newton_iterations = report.newton_iterations.max(r.newton_iterations);
                    report.ksp_iterations.extend(r.ksp_iterations);
                    report.residuals = r.residuals;
                    report.cuts += r.cuts;
                    report.factorisations += r.factorisations;
                    report.jacobians += r.jacobians;
                    report.residual_seconds += r.residual_seconds;
                    report.jacobian_seconds += r.jacobian_seconds;
                    report.solve_seconds += r.solve_seconds;
                }
                report.cuts += 1;
                Ok(report)
            }
            Err(e) => Err(e),
        }
    }

    fn newton(&mut self, t_new: f64) -> Result<StepReport> {
        let (idx, val) = self.dirichlet_entries(t_new);
        self.state.vector_mut().set_values(&idx, &val)?;
        self.state.vector_mut().assemble()?;
        self.state.update_ghosts()?;
        let mut snes = self.snes.take().expect("the FSI solver's SNES");
        let configured = self.configure(&mut snes);
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.state.vector())?;
        let clock = Instant::now();
        let solved = configured.map_err(|e| e.0).and_then(|_| {
            let mut step = newton::FsiStep::new(self, t_new);
            let outcome = snes.solve(&mut step, &mut x);
            outcome.map(|o| (o, std::mem::take(&mut step.report)))
        });
        self.snes = Some(snes);
        let (outcome, mut report) = solved.map_err(Error::runtime)?;
        self.state.vector_mut().copy_from(&x)?;
        self.state.update_ghosts()?;
        if !outcome.converged() {
            return Err(newton::not_converged(t_new, &outcome));
        }
        report.solve_seconds =
            (clock.elapsed().as_secs_f64() - report.residual_seconds - report.jacobian_seconds).max(0.0);
        report.newton_iterations = outcome.iterations;
        report.ksp_iterations = outcome.linear_per_iteration;
        report.residuals = outcome.residuals;
        Ok(report)
    }

    /// Operators, options and field splits of the linear solver, once: the
    /// splits need an assembled operator, so the first iterate's Jacobian
    /// is assembled here (and factored by the first solve).
    fn configure(&mut self, snes: &mut Snes) -> Result<()> {
        if self.configured {
            return Ok(());
        }
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        self.assemble_jacobian(&local)?;
        let ksp = snes.ksp();
        ksp.set_operators(
            self.jac.as_ref().expect("Jacobian present"),
            self.jac.as_ref().expect("Jacobian present"),
        )?;
        ksp.set_from_options()?;
        self.define_splits(ksp)?;
        self.refactor = true;
        self.configured = true;
        Ok(())
    }

    /// The assembly at `local` of the rows `rows` (residual local vector,
    /// smallest cell Jacobian on this rank), with the Jacobian if asked.
    pub(super) fn assemble_rows(&mut self, local: &[f64], rows: Rows, jacobian: bool) -> Result<(Vec<f64>, f64)> {
        by_dim!(self.mesh.dim, assemble(self, local, rows, jacobian))
    }

    /// Rebuild the PCD operators (if used) for the iterate `local`: the
    /// fluid on x = X + θd + (1−θ)dⁿ with c = u − (d − dⁿ)/Δt, as in the
    /// assembly (X + d and c = u when steady).
    pub(super) fn update_pcd(&self, local: &[f64]) -> Result<()> {
        let Some(pcd) = &self.pcd else {
            return Ok(());
        };
        let d = self.mesh.dim;
        let (disp, vel) = (&self.layout.fields[DISPLACEMENT], &self.layout.fields[VELOCITY]);
        let nn = self.mesh.n_nodes();
        let (mut positions, mut wind) = (vec![0.0; nn * d], vec![0.0; nn * d]);
        let (dt, theta) = self.transient.as_ref().map_or((None, 1.0), |t| (Some(t.dt), t.theta));
        for n in 0..nn {
            for i in 0..d {
                let k = disp.node_local[n] as usize + i;
                let old = self.transient.as_ref().map_or(0.0, |t| t.old[k]);
                positions[n * d + i] = self.mesh.node(n)[i] + theta * local[k] + (1.0 - theta) * old;
                if vel.node_local[n] >= 0 {
                    let grid = dt.map_or(0.0, |dt| (local[k] - old) / dt);
                    wind[n * d + i] = local[vel.node_local[n] as usize + i] - grid;
                }
            }
        }
        let state = PcdState {
            density: &self.density,
            viscosity: &self.viscosity,
            positions: &positions,
            wind: &wind,
            dt,
            theta,
            moved: true,
        };
        pcd.borrow_mut().update(self.mesh, &state)
    }

    /// The monolithic Jacobian at the current state against central
    /// differences of the residual, per block of structure displacement,
    /// fluid-mesh displacement, velocity and pressure (tiny meshes only).
    pub fn jacobian_blocks(
        &mut self,
        case: &crate::case::Case,
    ) -> Result<Vec<crate::petsc::jacobian_check::BlockError>> {
        let on_structure = self.on_structure.clone();
        let names = ["structure", "fluid mesh", "velocity", "pressure"];
        let blocks = crate::physics::owned_blocks(self.mesh, &self.layout, &names, |f, n| match f {
            DISPLACEMENT if on_structure[n] => 0,
            DISPLACEMENT => 1,
            VELOCITY => 2,
            _ => 3,
        });
        let perturb = crate::physics::jacobian_perturbation(case, &blocks.names)?;
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.state.vector())?;
        self.refactor = true;
        let comm = self.comm;
        let mut j = self.jac.as_ref().expect("Jacobian present").alias();
        let mut step = newton::FsiStep::new(self, self.time);
        crate::petsc::jacobian_check::check_blocks(comm, &mut step, &x, &mut j, &blocks, perturb)
            .map_err(Error::runtime)
    }

    /// Smallest corner Jacobian over all cells (all ranks) for the local
    /// state `local`: structure cells at X + d, fluid cells on the step's
    /// configuration.
    pub(super) fn min_cell_jacobian(&self, local: &[f64]) -> f64 {
        let d = self.mesh.dim;
        let disp = &self.layout.fields[DISPLACEMENT];
        let theta = self.transient.as_ref().map_or(1.0, |t| t.theta);
        let mut mine = f64::INFINITY;
        let mut x = Vec::with_capacity(8 * d);
        for c in 0..self.mesh.n_cells() {
            let fluid = self.is_fluid[self.mesh.cell_region[c] as usize];
            let w = if fluid { theta } else { 1.0 };
            x.clear();
            for &n in self.mesh.cell(c) {
                for i in 0..d {
                    let k = disp.node_local[n] as usize + i;
                    let old = self.transient.as_ref().map_or(0.0, |t| t.old[k]);
                    x.push(self.mesh.node(n)[i] + w * local[k] + (1.0 - w) * old);
                }
            }
            let corners: Vec<&[f64]> = x.chunks(d).collect();
            mine = mine.min(crate::mesh::corner_jacobian_min(d, &corners));
        }
        let mut all = 0.0f64;
        self.comm.all_reduce_into(&mine, &mut all, SystemOperation::min());
        all
    }

    /// Fluid force on the body made of the boundaries `tags` and the
    /// interface Γ (minus the fluid momentum residual summed over their nodes).
    pub fn force(&self, tags: &[String]) -> Result<Vec<f64>> {
        let d = self.mesh.dim;
        let ids: Vec<u32> = tags.iter().filter_map(|t| self.mesh.boundary_id(t)).collect();
        let vel = &self.layout.fields[VELOCITY];
        let no = self.mesh.n_owned_nodes;
        let mut on: Vec<bool> = (0..no).map(|n| self.on_structure[n] && vel.node_dof[n] >= 0).collect();
        for f in 0..self.mesh.n_faces() {
            if ids.contains(&self.mesh.face_tag[f]) {
                for &n in self.mesh.face(f) {
                    if n < no && vel.node_dof[n] >= 0 {
                        on[n] = true;
                    }
                }
            }
        }
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let (r, _) = by_dim!(d, assemble_ref(self, &local, Rows::FluidForces))?;
        let rv = crate::physics::local_to_global(self.comm, &self.layout, &r)?;
        let start = self.layout.rank_start;
        let mine: Vec<f64> = rv.read(|v| {
            let mut s = vec![0.0; d];
            for (n, _) in on.iter().enumerate().filter(|(_, &b)| b) {
                for i in 0..d {
                    s[i] -= v[vel.node_dof[n] as usize - start + i];
                }
            }
            s
        })?;
        let mut total = vec![0.0; d];
        self.comm
            .all_reduce_into(&mine[..], &mut total[..], SystemOperation::sum());
        Ok(total)
    }

    /// The fluid traction on the structure at the owned nodes of the
    /// interface faces tagged `tag`, on the deformed configuration: the
    /// nodal fluid force (minus the fluid momentum residual) over the lumped
    /// area ∫_Γ N_a, split along the area-weighted unit normal n_a that
    /// points out of the structure into the fluid: σ = t·n (tension
    /// positive), τ = |t − σn|. These are the σ and τ of the growth law.
    pub fn interface_stress(&self, tag: &str) -> Result<InterfaceStress> {
        let d = self.mesh.dim;
        let id = self.mesh.boundary_id(tag).ok_or_else(|| {
            Error::input(format!(
                "fsi: the mesh has no interface boundary `{tag}` (it has: {}); tag the fluid-structure faces",
                self.mesh.boundaries.join(", ")
            ))
        })?;
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let (fields, no) = (&self.layout.fields, self.mesh.n_owned_nodes);
        let (disp, vel) = (&fields[DISPLACEMENT], &fields[VELOCITY]);
        // Area-weighted normals (D comps) and areas, summed over ranks in
        // the displacement and velocity slots of a layout vector.
        let mut acc = Vector::new(self.comm, self.layout.n_owned)?;
        acc.set_all(0.0)?;
        let (idx, val) = if d == 2 {
            face_normals::<2, 2>(self, &local, id)
        } else {
            face_normals::<3, 4>(self, &local, id)
        };
        acc.add_values(&idx, &val)?;
        acc.assemble()?;
        let (r, _) = by_dim!(d, assemble_ref(self, &local, Rows::FluidForces))?;
        let rv = crate::physics::local_to_global(self.comm, &self.layout, &r)?;
        let start = self.layout.rank_start;
        let mut out = InterfaceStress {
            traction: vec![0.0; no * d],
            normal_stress: vec![0.0; no],
            shear_stress: vec![0.0; no],
            on: vec![false; no],
            max_abs_normal: 0.0,
            max_shear: 0.0,
            area: 0.0,
            force: vec![0.0; d],
        };
        let mut force = vec![0.0; d];
        let (a, res) = (acc.read(|v| v.to_vec())?, rv.read(|v| v.to_vec())?);
        let mut area = 0.0;
        for n in 0..no {
            if vel.node_dof[n] < 0 {
                continue;
            }
            let (ad, weight) = (disp.node_dof[n] as usize - start, a[vel.node_dof[n] as usize - start]);
            if weight <= 0.0 {
                continue;
            }
            let mut normal: Vec<f64> = (0..d).map(|i| a[ad + i]).collect();
            let len = normal.iter().map(|x| x * x).sum::<f64>().sqrt();
            normal.iter_mut().for_each(|x| *x /= len);
            let t: Vec<f64> = (0..d)
                .map(|i| -res[vel.node_dof[n] as usize - start + i] / weight)
                .collect();
            let sigma: f64 = t.iter().zip(&normal).map(|(a, b)| a * b).sum();
            let tau = t
                .iter()
                .zip(&normal)
                .map(|(ti, ni)| (ti - sigma * ni).powi(2))
                .sum::<f64>()
                .sqrt();
            out.traction[n * d..(n + 1) * d].copy_from_slice(&t);
            out.normal_stress[n] = sigma;
            out.shear_stress[n] = tau;
            out.on[n] = true;
            out.max_abs_normal = out.max_abs_normal.max(sigma.abs());
            out.max_shear = out.max_shear.max(tau);
            area += weight;
            for i in 0..d {
                force[i] += t[i] * weight;
            }
        }
        let (mut gn, mut gs, mut ga) = (0.0f64, 0.0f64, 0.0f64);
        self.comm
            .all_reduce_into(&out.max_abs_normal, &mut gn, SystemOperation::max());
        self.comm
            .all_reduce_into(&out.max_shear, &mut gs, SystemOperation::max());
        self.comm.all_reduce_into(&area, &mut ga, SystemOperation::sum());
        (out.max_abs_normal, out.max_shear, out.area) = (gn, gs, ga);
        self.comm
            .all_reduce_into(&force[..], &mut out.force[..], SystemOperation::sum());
        Ok(out)
    }

    /// Displacement (node-major), velocity and pressure at the owned nodes
    /// (zero where a field does not live).
    pub fn owned_values(&self) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let d = self.mesh.dim;
        let no = self.mesh.n_owned_nodes;
        let f = &self.layout.fields;
        let (mut disp, mut vel, mut p) = (vec![0.0; no * d], vec![0.0; no * d], vec![0.0; no]);
        for n in 0..no {
            for i in 0..d {
                disp[n * d + i] = local[f[DISPLACEMENT].node_local[n] as usize + i];
                if f[VELOCITY].node_local[n] >= 0 {
                    vel[n * d + i] = local[f[VELOCITY].node_local[n] as usize + i];
                }
            }
            if f[PRESSURE].node_local[n] >= 0 {
                p[n] = local[f[PRESSURE].node_local[n] as usize];
            }
        }
        Ok((disp, vel, p))
    }

    /// Positions x = X + d and velocities of every local node (node-major):
    /// the fluid velocity where it lives, the structure velocity elsewhere
    /// (equal on Γ). What the transport step reads.
    pub fn local_kinematics(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let d = self.mesh.dim;
        let f = &self.layout.fields;
        let nn = self.mesh.n_nodes();
        let (mut x, mut u) = (vec![0.0; nn * d], vec![0.0; nn * d]);
        for n in 0..nn {
            let k = f[DISPLACEMENT].node_local[n] as usize;
            for i in 0..d {
                x[n * d + i] = self.mesh.node(n)[i] + local[k + i];
                u[n * d + i] = if f[VELOCITY].node_local[n] >= 0 {
                    local[f[VELOCITY].node_local[n] as usize + i]
                } else {
                    self.transient.as_ref().map_or(0.0, |tr| tr.velocity[k + i])
                };
            }
        }
        Ok((x, u))
    }

    /// Warm start after the reference configuration changed: fluid velocity
    /// and pressure from owned-node values (node-major), displacement and
    /// structure velocity zero (no residual stress).
    pub fn set_flow_state(&mut self, velocity: &[f64], pressure: &[f64]) -> Result<()> {
        if let Some(tr) = self.transient.as_mut() {
            tr.previous = None;
        }
        self.refactor = true;
        let d = self.mesh.dim;
        let f = &self.layout.fields;
        let start = self.layout.rank_start;
        let no = self.mesh.n_owned_nodes;
        self.state.vector_mut().write(|v| {
            v.iter_mut().for_each(|x| *x = 0.0);
            for n in 0..no {
                if f[VELOCITY].node_dof[n] >= 0 {
                    for i in 0..d {
                        v[f[VELOCITY].node_dof[n] as usize - start + i] = velocity[n * d + i];
                    }
                }
                if f[PRESSURE].node_dof[n] >= 0 {
                    v[f[PRESSURE].node_dof[n] as usize - start] = pressure[n];
                }
            }
        })?;
        self.state.update_ghosts()?;
        if let Some(tr) = self.transient.as_mut() {
            tr.velocity.iter_mut().for_each(|x| *x = 0.0);
        }
        Ok(())
    }

    /// Node velocity of the displacement field (the structure velocity; the
    /// grid velocity in the fluid) at the owned nodes: with the state, what
    /// a time step starts from.
    pub fn owned_structure_velocity(&self) -> Vec<f64> {
        let d = self.mesh.dim;
        let disp = &self.layout.fields[DISPLACEMENT];
        let tr = self.transient.as_ref();
        (0..self.mesh.n_owned_nodes)
            .flat_map(|n| (0..d).map(move |i| (n, i)))
            .map(|(n, i)| tr.map_or(0.0, |tr| tr.velocity[disp.node_local[n] as usize + i]))
            .collect()
    }

    /// Continue from a saved state: displacement, velocity, pressure at the
    /// owned nodes and the structure velocity at every local node (all
    /// node-major).
    pub fn restore(
        &mut self,
        displacement: &[f64],
        velocity: &[f64],
        pressure: &[f64],
        structure_velocity: &[f64],
    ) -> Result<()> {
        self.set_flow_state(velocity, pressure)?;
        self.refactor = true;
        let d = self.mesh.dim;
        let disp = self.layout.fields[DISPLACEMENT].clone();
        let start = self.layout.rank_start;
        let no = self.mesh.n_owned_nodes;
        self.state.vector_mut().write(|v| {
            for n in 0..no {
                for i in 0..d {
                    v[disp.node_dof[n] as usize - start + i] = displacement[n * d + i];
                }
            }
        })?;
        self.state.update_ghosts()?;
        if let Some(tr) = self.transient.as_mut() {
            tr.previous = None;
            for n in 0..self.mesh.n_nodes() {
                for i in 0..d {
                    tr.velocity[disp.node_local[n] as usize + i] = structure_velocity[n * d + i];
                }
            }
        }
        Ok(())
    }

    /// The level before the current one and the step that led from it
    /// (the predictor's history), as local vectors of the layout.
    pub fn previous_level(&self) -> Option<(Vec<f64>, f64)> {
        self.transient.as_ref().and_then(|t| t.previous.clone())
    }

    pub fn set_previous_level(&mut self, previous: Option<(Vec<f64>, f64)>) {
        if let Some(t) = self.transient.as_mut() {
            t.previous = previous;
        }
    }

    /// What a checkpoint needs to continue this transient run exactly.
    pub fn snapshot(&self) -> Result<FsiSnapshot> {
        let tr = self.transient.as_ref().expect("a transient FSI run");
        let mut state = Vec::new();
        self.state.read_local_into(&mut state)?;
        Ok(FsiSnapshot {
            state,
            velocity: tr.velocity.clone(),
            previous: tr.previous.clone(),
            time: self.time,
            refactor: self.refactor,
            factored_dt: self.factored_dt,
            factored_at: if self.refactor { None } else { self.factored_at.clone() },
        })
    }

    /// Continue from `snap` as if the steps before had just been taken: the
    /// kept Jacobian is assembled and factored again from the inputs it was
    /// built from, so the next Newton iterations are those of the
    /// uninterrupted run.
    pub fn resume(&mut self, snap: FsiSnapshot) -> Result<()> {
        let n = self.layout.n_owned;
        self.state.vector_mut().write(|v| v.copy_from_slice(&snap.state[..n]))?;
        self.state.update_ghosts()?;
        self.time = snap.time;
        let tr = self.transient.as_mut().expect("a transient FSI run");
        tr.old.clone_from(&snap.state);
        tr.velocity = snap.velocity;
        tr.previous = snap.previous;
        self.refactor = snap.refactor;
        self.factored_dt = snap.factored_dt;
        if let (false, Some(inputs)) = (snap.refactor, snap.factored_at) {
            self.refactor_at(&inputs)?;
        }
        Ok(())
    }

    /// Assemble the Jacobian at `inputs` and factor it (set up the solver),
    /// with the old level and Δt it was built with.
    fn refactor_at(&mut self, inputs: &JacobianInputs) -> Result<()> {
        let tr = self.transient.as_mut().expect("a transient FSI run");
        let old = std::mem::replace(&mut tr.old, inputs.old.clone());
        let dt = std::mem::replace(&mut tr.dt, inputs.dt);
        let result = self.assemble_and_factor(&inputs.iterate);
        let tr = self.transient.as_mut().expect("a transient FSI run");
        (tr.old, tr.dt) = (old, dt);
        result?;
        self.assembled_at = Some(inputs.clone());
        self.factored_at = Some(inputs.clone());
        Ok(())
    }

    fn assemble_and_factor(&mut self, iterate: &[f64]) -> Result<()> {
        self.assemble_jacobian(iterate)?;
        let mut snes = self.snes.take().expect("the FSI solver's SNES");
        let result = (|| -> Result<()> {
            let ksp = snes.ksp();
            let jac = self.jac.as_ref().expect("Jacobian present");
            ksp.set_operators(jac, jac)?;
            ksp.set_from_options()?;
            self.define_splits(ksp)?;
            ksp.set_reuse_preconditioner(false)?;
            ksp.set_up()?;
            Ok(())
        })();
        self.snes = Some(snes);
        self.configured = true;
        result
    }

    /// Displacement at the node closest to `point` (reference positions).
    pub fn displacement_at(&self, point: &[f64]) -> Result<(Vec<f64>, f64)> {
        let (disp, _, _) = self.owned_values()?;
        let d = self.mesh.dim;
        let coords = &self.mesh.coords[..self.mesh.n_owned_nodes * d];
        Ok(crate::physics::nearest_node_value(
            self.comm, d, coords, &disp, d, point,
        ))
    }

    pub fn ksp_description(&self) -> Result<String> {
        Ok(self.snes.as_ref().expect("the FSI solver's SNES").description()?)
    }
}

/// The monolithic system's fields: displacement everywhere, velocity and
/// pressure on the fluid regions (those whose material has no law).
pub fn field_specs(case: &LoadedCase, mesh: &crate::mesh::Mesh) -> Vec<crate::fem::FieldSpec> {
    let fluid: Vec<String> = mesh
        .regions
        .iter()
        .filter(|r| case.case.materials.get(*r).is_some_and(|m| m.law.is_none()))
        .cloned()
        .collect();
    let spec = |name: &str, ncomp: usize, regions: Vec<String>| crate::fem::FieldSpec {
        name: name.into(),
        ncomp,
        regions,
    };
    vec![
        spec("displacement", mesh.dim, vec![]),
        spec("velocity", mesh.dim, fluid.clone()),
        spec("pressure", 1, fluid),
    ]
}

/// Pseudo-elastic Lamé parameters per local cell, stiffened by
/// (mean fluid cell volume / volume)^χ.
fn ale_coefficients(
    mesh: &LocalMesh,
    comm: &SimpleCommunicator,
    is_fluid: &[bool],
    poisson: f64,
    stiffening: f64,
) -> Vec<(f64, f64)> {
    let d = mesh.dim;
    let npc = mesh.nodes_per_cell();
    let mut x = vec![0.0; npc * d];
    let volumes: Vec<f64> = (0..mesh.n_cells())
        .map(|c| {
            mesh.cell_coords_into(c, &mut x);
            if d == 2 {
                cell_volume::<2, 4>(&x)
            } else {
                cell_volume::<3, 8>(&x)
            }
        })
        .collect();
    let fluid = |c: usize| is_fluid[mesh.cell_region[c] as usize];
    let (mut total, mut count) = (0.0f64, 0u64);
    let mine: f64 = (0..mesh.n_cells()).filter(|&c| fluid(c)).map(|c| volumes[c]).sum();
    let mine_n = (0..mesh.n_cells()).filter(|&c| fluid(c)).count() as u64;
    comm.all_reduce_into(&mine, &mut total, SystemOperation::sum());
    comm.all_reduce_into(&mine_n, &mut count, SystemOperation::sum());
    let mean = total / count.max(1) as f64;
    let (lambda, mu) = lame(1.0, poisson);
    volumes
        .iter()
        .map(|v| {
            let f = (mean / v).powf(stiffening);
            (f * lambda, f * mu)
        })
        .collect()
}

fn cell_volume<const D: usize, const N: usize>(x: &[f64]) -> f64 {
    let e = Q1::<D, N>::new(2);
    let mut g = [[0.0; D]; N];
    (0..e.rule.len())
        .map(|q| e.gradients(q, x, &mut g) * e.rule.weights[q])
        .sum()
}

fn assemble_ref<const D: usize, const N: usize, const M: usize>(
    s: &Fsi,
    local: &[f64],
    rows: Rows,
) -> Result<(Vec<f64>, f64)> {
    assemble_impl::<D, N, M>(s, local, rows, None)
}

fn assemble<const D: usize, const N: usize, const M: usize>(
    s: &mut Fsi,
    local: &[f64],
    rows: Rows,
    jacobian: bool,
) -> Result<(Vec<f64>, f64)> {
    if !jacobian {
        return assemble_impl::<D, N, M>(s, local, rows, None);
    }
    let mut jac = s.jac.take();
    let out = assemble_impl::<D, N, M>(s, local, rows, jac.as_mut());
    s.jac = jac;
    out
}

/// Residual (local vector) and smallest element Jacobian; with `jac`, the
/// exact tangent. `M` = N (2D + 1): velocity and pressure, then displacement.
fn assemble_impl<const D: usize, const N: usize, const M: usize>(
    s: &Fsi,
    local: &[f64],
    rows: Rows,
    mut jac: Option<&mut Matrix>,
) -> Result<(Vec<f64>, f64)> {
    let e = Q1::<D, N>::new(2);
    // The Neo-Hooke mesh energy is integrated at the corners: its log J
    // barrier then guards every corner Jacobian (the inversion check's
    // measure), not only the Gauss points'.
    let e_mesh = Q1::<D, N>::at_vertices();
    let mesh = s.mesh;
    let nv = D + 1;
    let nu = N * nv;
    let f = &s.layout.fields;
    let (disp, vel, pres) = (&f[DISPLACEMENT], &f[VELOCITY], &f[PRESSURE]);
    let mut r = vec![0.0; s.layout.n_local()];
    let mut x = vec![0.0; N * D];
    let mut de = vec![0.0; N * D];
    let mut re = vec![0.0; N * D];
    let mut ke = vec![0.0; N * D * N * D];
    let mut ddofs = vec![0 as Int; N * D];
    let zero_force = [[0.0; D]; MAX_POINTS];
    let mut min_j = f64::INFINITY;
    // Per-cell scratch, allocated once.
    let (mut d_old, mut v_old, mut r_old) = (vec![0.0; N * D], vec![0.0; N * D], vec![0.0; N * D]);
    let (mut old, mut up, mut rf) = (vec![0.0; nu], vec![0.0; nu], vec![0.0; nu]);
    let (mut cols, mut row_pos, mut row_dof) = (vec![0 as Int; M], vec![0usize; nu], vec![0 as Int; nu]);
    let (mut moved, mut ug) = (vec![0.0; N * D], vec![0.0; N * D]);
    let mut kf = vec![0.0; nu * M];
    let mut rd = vec![Dual::<M>::from_f64(0.0); nu];
    for c in 0..mesh.n_cells() {
        let reg = mesh.cell_region[c] as usize;
        let nodes = mesh.cell(c);
        mesh.cell_coords_into(c, &mut x);
        for (a, &n) in nodes.iter().enumerate() {
            for i in 0..D {
                de[a * D + i] = local[disp.node_local[n] as usize + i];
                ddofs[a * D + i] = disp.node_dof[n] + i as Int;
            }
        }
        if !s.is_fluid[reg] {
            if rows == Rows::FluidForces {
                continue;
            }
            let law = s.laws[reg].as_ref().expect("structure regions have a law");
            let rho_b = [0.0; D];
            let mj = solid::kernels::cell(&e, &x, &de, law, &rho_b, &mut re, jac.is_some().then_some(&mut ke[..]));
            min_j = min_j.min(mj);
            if let Some(tr) = &s.transient {
                // M (d − dⁿ)/(θΔt²) − M vⁿ/(θΔt) + θ f(d) + (1 − θ) f(dⁿ)
                let (theta, dt) = (tr.theta, tr.dt);
                for (a, &n) in nodes.iter().enumerate() {
                    for i in 0..D {
                        d_old[a * D + i] = tr.old[disp.node_local[n] as usize + i];
                        v_old[a * D + i] = tr.velocity[disp.node_local[n] as usize + i];
                    }
                }
                solid::kernels::cell(&e, &x, &d_old, law, &rho_b, &mut r_old, None);
                let mass = solid::consistent_mass::<D, N>(&e, &x, s.density[reg]);
                for k in 0..N * D {
                    let mut inertia = 0.0;
                    for l in 0..N * D {
                        inertia +=
                            mass[k * N * D + l] * ((de[l] - d_old[l]) / (theta * dt * dt) - v_old[l] / (theta * dt));
                    }
                    re[k] = inertia + theta * re[k] + (1.0 - theta) * r_old[k];
                }
                for (kk, m) in ke.iter_mut().zip(&mass) {
                    *kk = theta * *kk + m / (theta * dt * dt);
                }
            }
            for k in 0..N * D {
                r[disp.node_local[nodes[k / D]] as usize + k % D] += re[k];
            }
            if let Some(j) = jac.as_deref_mut() {
                j.add_values(&ddofs, &ddofs, &ke)?;
            }
            continue;
        }
        // Fluid cell on the moved mesh: x^{n+θ} = X + θd + (1−θ)dⁿ with the
        // grid velocity (d − dⁿ)/Δt (transient), or X + d (steady).
        let (dt, theta) = s.transient.as_ref().map_or((None, 1.0), |t| (Some(t.dt), t.theta));
        let k = Coefficients {
            density: s.density[reg],
            viscosity: s.viscosity[reg],
            dt,
            theta,
            laplacian: s.laplacian,
        };
        d_old.fill(0.0);
        old.fill(0.0);
        if let Some(tr) = &s.transient {
            for (a, &n) in nodes.iter().enumerate() {
                for i in 0..D {
                    d_old[a * D + i] = tr.old[disp.node_local[n] as usize + i];
                    old[a * nv + i] = tr.old[vel.node_local[n] as usize + i];
                }
                old[a * nv + D] = tr.old[pres.node_local[n] as usize];
            }
        }
        let inv_dt = dt.map_or(0.0, |dt| 1.0 / dt);
        for (a, &n) in nodes.iter().enumerate() {
            let redirect = rows == Rows::Coupled && s.on_structure[n];
            for i in 0..D {
                up[a * nv + i] = local[vel.node_local[n] as usize + i];
                cols[a * nv + i] = vel.node_dof[n] + i as Int;
                // Γ: the momentum rows join the structure's displacement rows.
                let (pos, dof) = if redirect {
                    (disp.node_local[n] as usize + i, disp.node_dof[n] + i as Int)
                } else {
                    (vel.node_local[n] as usize + i, vel.node_dof[n] + i as Int)
                };
                row_pos[a * nv + i] = pos;
                row_dof[a * nv + i] = dof;
            }
            up[a * nv + D] = local[pres.node_local[n] as usize];
            cols[a * nv + D] = pres.node_dof[n];
            row_pos[a * nv + D] = pres.node_local[n] as usize;
            row_dof[a * nv + D] = pres.node_dof[n];
            for i in 0..D {
                cols[nu + a * D + i] = disp.node_dof[n] + i as Int;
            }
        }
        for k in 0..N * D {
            moved[k] = x[k] + theta * de[k] + (1.0 - theta) * d_old[k];
        }
        {
            let corners: [&[f64]; N] = std::array::from_fn(|a| &moved[a * D..(a + 1) * D]);
            min_j = min_j.min(crate::mesh::corner_jacobian_min(D, &corners));
        }
        if let Some(j) = jac.as_deref_mut() {
            let z: Vec<Dual<M>> = (0..M)
                .map(|k| Dual::variable(if k < nu { up[k] } else { de[k - nu] }, k))
                .collect();
            let xd: Vec<Dual<M>> = (0..N * D)
                .map(|k| z[nu + k] * theta + (x[k] + (1.0 - theta) * d_old[k]))
                .collect();
            let ug: Vec<Dual<M>> = (0..N * D).map(|k| (z[nu + k] - d_old[k]) * inv_dt).collect();
            let data = CellData {
                x: &xd,
                grid_velocity: &ug,
                old: &old,
                force_new: &zero_force,
                force_old: &zero_force,
            };
            fluid_kernels::cell_residual(&e, &data, &k, &z[..nu], &mut rd);
            for i in 0..nu {
                rf[i] = rd[i].v;
                kf[i * M..(i + 1) * M].copy_from_slice(&rd[i].d);
            }
            j.add_values(&row_dof, &cols, &kf)?;
            // The fluid momentum rows of Γ went to the displacement rows; the
            // Γ velocity rows get their own equation (identity when steady,
            // the kinematic row in time), so their diagonal must exist.
            for (a, &n) in nodes.iter().enumerate() {
                if rows == Rows::Coupled && s.on_structure[n] {
                    for i in 0..D {
                        j.add_values(&[cols[a * nv + i]], &[cols[a * nv + i]], &[0.0])?;
                    }
                }
            }
        } else {
            for k in 0..N * D {
                ug[k] = (de[k] - d_old[k]) * inv_dt;
            }
            let data = CellData {
                x: &moved,
                grid_velocity: &ug,
                old: &old,
                force_new: &zero_force,
                force_old: &zero_force,
            };
            fluid_kernels::cell_residual(&e, &data, &k, &up, &mut rf);
        }
        for i in 0..nu {
            r[row_pos[i]] += rf[i];
        }
        if rows == Rows::FluidForces {
            continue;
        }
        // Mesh equations on the displacement rows of fluid-only nodes:
        // linear pseudo-elasticity K d, or a Neo-Hooke pseudo-solid (its
        // energy grows without bound as a cell collapses).
        let (lambda, mu) = s.ale_lame[c];
        let nd = N * D;
        if s.ale_neo_hooke {
            let law = Law::NeoHooke { lambda, mu };
            let tangent = jac.is_some().then_some(&mut ke[..]);
            solid::kernels::cell(&e_mesh, &x, &de, &law, &[0.0; D], &mut re, tangent);
        } else {
            ale::kernels::stiffness(&e, &x, lambda, mu, &mut ke);
            for row in 0..nd {
                re[row] = ke[row * nd..(row + 1) * nd]
                    .iter()
                    .zip(&de)
                    .map(|(k, d)| k * d)
                    .sum::<f64>();
            }
        }
        for (a, &n) in nodes.iter().enumerate() {
            if s.on_structure[n] {
                continue;
            }
            for i in 0..D {
                let row = a * D + i;
                let kr = &ke[row * nd..(row + 1) * nd];
                r[disp.node_local[n] as usize + i] += re[row];
                if let Some(j) = jac.as_deref_mut() {
                    j.add_values(&[ddofs[row]], &ddofs, kr)?;
                }
            }
        }
    }
    // Transient: on Γ, u − v_S(d) = 0 with v_S = (d − dⁿ)/(θΔt) − (1 − θ)/θ vⁿ.
    if let (Some(tr), Rows::Coupled) = (&s.transient, rows) {
        let c = 1.0 / (tr.theta * tr.dt);
        for n in (0..mesh.n_owned_nodes).filter(|&n| s.on_structure[n] && vel.node_dof[n] >= 0) {
            for i in 0..D {
                let (ku, kd) = (vel.node_local[n] as usize + i, disp.node_local[n] as usize + i);
                let v_s = (local[kd] - tr.old[kd]) * c - (1.0 - tr.theta) / tr.theta * tr.velocity[kd];
                r[ku] += local[ku] - v_s;
                if let Some(j) = jac.as_deref_mut() {
                    let (du, dd) = (vel.node_dof[n] + i as Int, disp.node_dof[n] + i as Int);
                    j.add_values(&[du], &[du, dd], &[1.0, -c])?;
                }
            }
        }
    }
    Ok((r, min_j))
}

/// (dofs, values) adding, for every node of the faces tagged `tag`, the
/// face-area-weighted unit normal out of the structure (displacement
/// slots) and the lumped area ∫ N_a (first velocity slot), deformed
/// configuration.
fn face_normals<const D: usize, const NF: usize>(s: &Fsi, local: &[f64], tag: u32) -> (Vec<Int>, Vec<f64>) {
    let face = crate::fem::FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let (disp, vel) = (&s.layout.fields[DISPLACEMENT], &s.layout.fields[VELOCITY]);
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let mut x = vec![0.0; NF * D];
    for f in 0..mesh.n_faces() {
        if mesh.face_tag[f] != tag {
            continue;
        }
        let nodes = mesh.face(f);
        for (a, &n) in nodes.iter().enumerate() {
            for i in 0..D {
                x[a * D + i] = mesh.node(n)[i] + local[disp.node_local[n] as usize + i];
            }
        }
        // The face's cell decides the orientation: flip when it is fluid.
        let structure_cell = !s.is_fluid[mesh.cell_region[mesh.face_cell[f]] as usize];
        for q in 0..face.rule.len() {
            let (ds, normal) = face.measure_and_normal(q, &x);
            // Orientation from the reference cell (its centroid is inside it).
            let sign = crate::fem::assembly::outward_sign(mesh, f, &face.position(q, &x_ref(mesh, f)), &normal)
                * if structure_cell { 1.0 } else { -1.0 };
            let w = ds * face.rule.weights[q];
            for (a, &n) in nodes.iter().enumerate() {
                if vel.node_dof[n] < 0 {
                    continue;
                }
                let na = face.values[q][a];
                for i in 0..D {
                    idx.push(disp.node_dof[n] + i as Int);
                    val.push(sign * w * na * normal[i]);
                }
                idx.push(vel.node_dof[n]);
                val.push(w * na);
            }
        }
    }
    (idx, val)
}

/// Reference coordinates of the nodes of face `f`.
fn x_ref(mesh: &LocalMesh, f: usize) -> Vec<f64> {
    mesh.face(f).iter().flat_map(|&n| mesh.node(n).to_vec()).collect()
}

#[cfg(test)]
mod tests {
    use super::chord_keeps_pace;

    #[test]
    fn kept_jacobian_must_reach_the_tolerance_within_the_iterations_left() {
        // 0.1 per iteration: 8 iterations from 1 to 1e-8.
        assert!(chord_keeps_pace(0.1, 1.0, 1e-8, 20));
        assert!(chord_keeps_pace(0.1, 1.0, 1e-8, 15));
        assert!(!chord_keeps_pace(0.1, 1.0, 1e-8, 14));
        // 0.5 per iteration: 26.6 iterations, more than a budget of 25 holds.
        assert!(!chord_keeps_pace(0.5, 1.0, 1e-8, 25));
        // Near the end: 3.3 iterations left to do.
        assert!(chord_keeps_pace(0.5, 1e-7, 1e-8, 10));
        assert!(!chord_keeps_pace(0.5, 1e-7, 1e-8, 9));
        // No contraction at all, or a rise: never keeps pace; converged: always.
        assert!(!chord_keeps_pace(1.0, 1.0, 1e-8, 100));
        assert!(!chord_keeps_pace(f64::NAN, 1.0, 1e-8, 100));
        assert!(chord_keeps_pace(0.9, 1e-9, 1e-8, 0));
    }
}
