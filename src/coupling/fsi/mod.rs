//! Monolithic ALE fluid–structure interaction (paper eqs. 1–13), steady
//! and transient.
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
//! Linear solves under `-fsi_` (MUMPS LU by default, or the fieldsplit
//! preset).
//!
//! Files: this one (the solver's state and set-up), `assembly` (cell
//! loops: residual and Jacobian of all rows), `newton` (the nonlinear
//! problem SNES solves, its line search and kept Jacobian), `solve` (one
//! step: SNES set-up, splits, time-step cuts), `observe` (forces, interface
//! stresses, probes), `state` (warm starts, restart snapshots).

mod newton;

use crate::case::{AleModel, BoundaryField, BoundaryKind, FsiSolver, LoadedCase, NewtonReference, ViscousForm};
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::dual::{Dual, Scalar};
use crate::fem::sparsity::{for_each_row_pattern, preallocate, preallocate_blocks, preallocate_by_node};
use crate::fem::{DofLayout, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{
    BlockMatrix, FieldNumbering, GhostedVector, Int, Ksp, NullSpace, Options, Snes, SystemMatrix, Vector,
};
use crate::physics::by_dim;
use crate::physics::fluid::kernels::{self as fluid_kernels, CellData, Coefficients, MAX_POINTS};
use crate::physics::fluid::pcd::{split_layout, Pcd, PcdSetup, PcdState};
use crate::physics::materials::{lame, Law};
use crate::physics::Discrete;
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

/// The contraction that keeps the Jacobian: transient runs that keep their
/// preconditioner (LU factors, or the fieldsplit blocks' AMG hierarchies)
/// only (0: off).
fn chord_contraction(c: &crate::case::Case) -> f64 {
    let keeps_preconditioner = match c.fsi.solver {
        FsiSolver::Lu => c.fsi.lu_reuse_iterations > 0,
        FsiSolver::Fieldsplit => c.fsi.fieldsplit_reuse_growth > 0.0,
    };
    if !c.time.steady && keeps_preconditioner {
        c.fsi.jacobian_reuse_contraction
    } else {
        0.0
    }
}

/// When a Newton iteration keeps the last iteration's preconditioner for
/// its fresh Jacobian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Reuse {
    /// A new preconditioner at every iteration.
    Never,
    /// LU: while a solve with the kept factors takes at most this many
    /// GMRES iterations.
    Iterations(usize),
    /// Fieldsplit: while a solve takes at most this factor times the
    /// iterations of the solve right after the preconditioner was built.
    Growth(f64),
}

impl Reuse {
    fn of_case(c: &crate::case::Case) -> Reuse {
        match c.fsi.solver {
            FsiSolver::Lu if !c.time.steady && c.fsi.lu_reuse_iterations > 0 => {
                Reuse::Iterations(c.fsi.lu_reuse_iterations)
            }
            FsiSolver::Fieldsplit if !c.time.steady && c.fsi.fieldsplit_reuse_growth > 0.0 => {
                Reuse::Growth(c.fsi.fieldsplit_reuse_growth)
            }
            _ => Reuse::Never,
        }
    }

    pub(super) fn enabled(self) -> bool {
        self != Reuse::Never
    }

    /// The kept Jacobian is the factored one (LU): every fresh Jacobian is
    /// factored, and a kept one carries over to the next step. Otherwise
    /// (fieldsplit) the preconditioner follows its own rule and a kept
    /// Jacobian serves the rest of its step only.
    pub(super) fn factors_every_jacobian(self) -> bool {
        matches!(self, Reuse::Iterations(_))
    }

    /// Whether a solve of `iterations` calls for a new preconditioner; the
    /// first solve after a rebuild took `fresh`.
    pub(super) fn exceeded(self, iterations: usize, fresh: usize) -> bool {
        match self {
            Reuse::Never => true,
            Reuse::Iterations(limit) => iterations > limit,
            Reuse::Growth(factor) => iterations as f64 > factor * fresh.max(1) as f64,
        }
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

/// Added to [`FIELDSPLIT_OPTIONS`] on 3D meshes. Each block is applied
/// once per outer iteration (one AMG V-cycle on the displacement block, one
/// Schur-complement sweep on the fluid block) and the outer Krylov method
/// absorbs the inexactness: on `fsi-block-3d` a step costs less than half
/// of what inner GMRES solves to 1e-6 cost (`scripts/bench-fsi-3d`).
/// Aggressive coarsening cuts the cost of the 27-point vector stencils'
/// V-cycles (measured with the inner solves, 1.4e5
/// unknowns, 1 rank: 62 s per step instead of 101 s without it); in 2D
/// (FSI1 H4, H2) it gained nothing measurable. The outer solve is inexact
/// (relative tolerance 2e-3: an inexact Newton method with a fixed forcing
/// term): on `fsi-block-3d` Newton takes 4 iterations instead of 3, but the
/// outer iterations of a step halve (88 to 42 at 5.4e5 unknowns with 3e-3)
/// and grow less with the mesh; 3e-3 took 5 Newton iterations at 3.3e4
/// unknowns, 2e-3 takes 4. Newton's own tolerance is unchanged.
pub const FIELDSPLIT_OPTIONS_3D: &str = "-fsi_ksp_rtol 2e-3 -fsi_fieldsplit_displacement_ksp_type preonly \
-fsi_fieldsplit_fluid_ksp_type preonly \
-fsi_fieldsplit_displacement_pc_hypre_boomeramg_agg_nl 1 \
-fsi_fieldsplit_displacement_pc_hypre_boomeramg_P_max 4 \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_agg_nl 1 \
-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_hypre_boomeramg_P_max 4";

/// The solver tree of the 3D fieldsplit preset, in which every inner
/// solver is applied once (BoomerAMG V-cycles, the PCD shell): with
/// exactly these the outer Krylov method sees a fixed preconditioner.
const APPLIED_ONCE: [(&str, &str); 11] = [
    ("-fsi_pc_type", "fieldsplit"),
    ("-fsi_fieldsplit_displacement_ksp_type", "preonly"),
    ("-fsi_fieldsplit_displacement_pc_type", "hypre"),
    ("-fsi_fieldsplit_fluid_ksp_type", "preonly"),
    ("-fsi_fieldsplit_fluid_pc_type", "fieldsplit"),
    ("-fsi_fieldsplit_fluid_fieldsplit_velocity_ksp_type", "preonly"),
    ("-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_type", "hypre"),
    ("-fsi_fieldsplit_fluid_fieldsplit_pressure_ksp_type", "preonly"),
    ("-fsi_fieldsplit_fluid_fieldsplit_pressure_pc_type", "shell"),
    ("-fsi_pcd_laplace_ksp_type", "preonly"),
    ("-fsi_pcd_mass_ksp_type", "preonly"),
];

/// Field indices in the layout.
pub(super) const DISPLACEMENT: usize = 0;
pub(super) const VELOCITY: usize = 1;
pub(super) const PRESSURE: usize = 2;

struct VelocityBc {
    tags: Vec<u32>,
    values: Vec<Expr>,
}

/// Fluid load on the interface at the owned nodes (see
/// [`Fsi::interface_stress`]); zero off Γ.
pub struct InterfaceStress {
    /// The traction t (Pa, node-major).
    pub traction: Vec<f64>,
    /// The growth law's σ and τ, in the stress measure asked for.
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

impl InterfaceStress {
    fn zeros(n_owned: usize, dim: usize) -> InterfaceStress {
        InterfaceStress {
            traction: vec![0.0; n_owned * dim],
            normal_stress: vec![0.0; n_owned],
            shear_stress: vec![0.0; n_owned],
            on: vec![false; n_owned],
            max_abs_normal: 0.0,
            max_shear: 0.0,
            area: 0.0,
            force: vec![0.0; dim],
        }
    }

    /// Node `n` of Γ: its traction, and σ, τ of the `measured` load.
    fn add_node(&mut self, n: usize, traction: &[f64], measured: &[f64], normal: &[f64], area: f64) {
        let d = traction.len();
        let sigma: f64 = measured.iter().zip(normal).map(|(a, b)| a * b).sum();
        let tau = measured
            .iter()
            .zip(normal)
            .map(|(m, ni)| (m - sigma * ni).powi(2))
            .sum::<f64>()
            .sqrt();
        self.traction[n * d..(n + 1) * d].copy_from_slice(traction);
        self.normal_stress[n] = sigma;
        self.shear_stress[n] = tau;
        self.on[n] = true;
        self.max_abs_normal = self.max_abs_normal.max(sigma.abs());
        self.max_shear = self.max_shear.max(tau);
        self.area += area;
        for (f, t) in self.force.iter_mut().zip(traction) {
            *f += t * area;
        }
    }

    /// The totals and extremes over all ranks.
    fn reduce(&mut self, comm: &SimpleCommunicator) {
        let mine = [self.max_abs_normal, self.max_shear];
        let mut max = [0.0f64; 2];
        comm.all_reduce_into(&mine[..], &mut max[..], SystemOperation::max());
        [self.max_abs_normal, self.max_shear] = max;
        let mut sums = self.force.clone();
        sums.push(self.area);
        let mut all = vec![0.0; sums.len()];
        comm.all_reduce_into(&sums[..], &mut all[..], SystemOperation::sum());
        self.area = all.pop().unwrap_or(0.0);
        self.force = all;
    }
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
    pub(super) on_structure: Vec<bool>,
    /// Per owned node of Γ: the fluid's lumped mass Σ ρ V_c / n and
    /// viscous stiffness Σ μ V_c / (n h_c²) around it (zero elsewhere).
    /// A kinematic row is scaled by mass/(θΔt) + stiffness, the size of
    /// the momentum row it replaces, so that its residual is a force like
    /// the rows around it and |R| weighs all rows alike.
    pub(super) kinematic_weights: Vec<[f64; 2]>,
    velocity_bcs: Vec<VelocityBc>,
    /// Slip faces and the velocity component each holds at zero.
    slip_faces: Vec<(usize, usize)>,
    fixed_tags: Vec<u32>,
    /// The structure is held in place (a rigid body in the flow).
    rigid: bool,
    /// In an Option so that assembly can fill it while reading the solver.
    pub(super) jac: Option<SystemMatrix>,
    /// Newton (SNES, prefix `-fsi_`) with its linear solver; taken out of
    /// the solver while it solves.
    snes: Option<Snes>,
    /// The linear solver has its operators, options and field splits.
    configured: bool,
    /// The matrix holds the Jacobian at the current state (assembled to
    /// configure the solver), so the first Newton iteration can use it.
    pub(super) jacobian_at_state: bool,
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
    /// Newton's tolerance in a time step is relative to |R| at the step's
    /// start too (`fsi.newton_reference = "step-start"`), which is then
    /// kept here for the coming step.
    pub(super) relative_to_start: bool,
    pub(super) start_norm: Option<f64>,
    pub(super) newton_max: usize,
    /// When the preconditioner (LU factors, or the splits' blocks and AMG
    /// hierarchies) is kept for the next Newton iteration.
    pub(super) reuse: Reuse,
    /// Iterations of the last solve with a freshly built preconditioner.
    pub(super) fresh_iterations: usize,
    /// The linear solver's configured iteration limit (read once its
    /// options are set; a kept block preconditioner is held to less).
    pub(super) linear_max_iterations: Option<usize>,
    /// Keep the Jacobian with its factorisation while Newton contracts |R|
    /// by at least this factor per iteration (0: never; see
    /// `fsi.jacobian_reuse_contraction`).
    pub(super) jacobian_reuse_contraction: f64,
    /// Anderson acceleration depth of the kept-Jacobian iterations.
    pub(super) anderson_depth: usize,
    /// Apply a kept Jacobian turned with the structure (`fsi.corotate`).
    pub(super) corotate: bool,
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
    /// Outer iterations of the first solve with the kept preconditioner.
    pub fresh_iterations: usize,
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
    /// The structure rows' terms that one step's Newton iterations share.
    structure: StructureStep,
}

mod assembly;
mod corotation;
mod observe;
mod solve;
mod state;

use assembly::*;

impl<'m> Fsi<'m> {
    pub fn new(case: &LoadedCase, d: Discrete<'m>) -> Result<Self> {
        let Discrete { mesh, layout, comm } = d;
        let c = &case.case;
        let (mut is_fluid, mut density, mut viscosity, mut laws) = (vec![], vec![], vec![], vec![]);
        for name in &mesh.regions {
            let m = &c.materials[name];
            let fluid = m.law.is_none();
            is_fluid.push(fluid);
            density.push(m.density);
            viscosity.push(m.viscosity);
            laws.push((!fluid).then(|| Law::of_material(m)));
        }
        let bcs = flow_conditions(case, mesh)?;
        let (jac, snes) = monolithic_solver(case, mesh, comm, &layout, &is_fluid)?;
        let n = layout.n_owned;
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
            kinematic_weights: Vec::new(),
            velocity_bcs: bcs.velocity,
            slip_faces: bcs.slip_faces,
            fixed_tags: bcs.fixed_tags,
            rigid: c.growth.as_ref().is_some_and(|g| g.rigid),
            jac: Some(jac),
            snes: Some(snes),
            configured: false,
            jacobian_at_state: false,
            residual_scale: 0.0,
            splits_defined: false,
            pcd: None,
            outflow_tags: bcs.outflow_tags,
            state,
            dirichlet_rows: Vec::new(),
            newton_rtol: c.solver.newton_rtol,
            relative_to_start: c.fsi.newton_reference == NewtonReference::StepStart,
            start_norm: None,
            newton_max: c.solver.newton_max_iterations,
            reuse: Reuse::of_case(c),
            fresh_iterations: 0,
            linear_max_iterations: None,
            jacobian_reuse_contraction: chord_contraction(c),
            anderson_depth: c.fsi.anderson_depth,
            corotate: c.fsi.corotate,
            refactor: true,
            factored_dt: 0.0,
            assembled_at: None,
            factored_at: None,
            transient: None,
            time: 0.0,
        };
        f.on_structure = f.structure_nodes()?;
        f.kinematic_weights = f.interface_fluid_weights()?;
        if !c.time.steady {
            f.transient = Some(Transient {
                dt: c.time.dt,
                theta: c.time.theta,
                old: vec![0.0; f.layout.n_local()],
                velocity: vec![0.0; f.layout.n_local()],
                previous: None,
                structure: StructureStep::default(),
            });
        }
        let (idx, _) = f.dirichlet_entries(0.0);
        f.dirichlet_rows = crate::physics::owned_rows_among(comm, &f.layout, &idx)?;
        if let Some(SystemMatrix::Blocks(blocks)) = f.jac.as_mut() {
            blocks.constrain(comm, &f.layout, &f.dirichlet_rows)?;
        }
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

    /// [`Fsi::kinematic_weights`]: the fluid cells of every rank around
    /// each owned node of Γ, summed in a layout vector (mass in the first
    /// velocity slot, stiffness in the second).
    fn interface_fluid_weights(&self) -> Result<Vec<[f64; 2]>> {
        let (d, vel) = (self.mesh.dim, &self.layout.fields[VELOCITY]);
        let npc = self.mesh.nodes_per_cell();
        let mut x = vec![0.0; npc * d];
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        for c in 0..self.mesh.n_cells() {
            let region = self.mesh.cell_region[c] as usize;
            if !self.is_fluid[region] {
                continue;
            }
            self.mesh.cell_coords_into(c, &mut x);
            let volume = if d == 2 {
                cell_volume::<2, 4>(&x)
            } else {
                cell_volume::<3, 8>(&x)
            };
            let h2 = volume.powf(2.0 / d as f64);
            let share = volume / npc as f64;
            for &n in self
                .mesh
                .cell(c)
                .iter()
                .filter(|&&n| self.on_structure[n] && vel.node_dof[n] >= 0)
            {
                idx.extend([vel.node_dof[n], vel.node_dof[n] + 1]);
                val.extend([share * self.density[region], share * self.viscosity[region] / h2]);
            }
        }
        let mut acc = Vector::new(self.comm, self.layout.n_owned)?;
        acc.set_all(0.0)?;
        acc.add_values(&idx, &val)?;
        acc.assemble()?;
        let sums = acc.read(|v| v.to_vec())?;
        Ok((0..self.mesh.n_owned_nodes)
            .map(|n| match vel.node_dof[n] {
                k if k >= 0 && self.on_structure[n] => {
                    let slot = k as usize - self.layout.rank_start;
                    [sums[slot], sums[slot + 1]]
                }
                _ => [0.0; 2],
            })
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

    /// The assembly at `local` of the rows `rows` (residual local vector,
    /// smallest cell Jacobian on this rank), with the Jacobian if asked.
    pub(super) fn assemble_rows(&mut self, local: &[f64], rows: Rows, jacobian: bool) -> Result<(Vec<f64>, f64)> {
        by_dim!(self.mesh.dim, assemble(self, local, rows, jacobian); 20; 56)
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
        let mut j = self.jac.as_ref().expect("Jacobian present").matrix().alias();
        let mut step = newton::FsiStep::new(self, self.time, false);
        crate::petsc::jacobian_check::check_blocks(comm, &mut step, &x, &mut j, &blocks, perturb)
            .map_err(Error::runtime)
    }

    /// The Jacobian's PETSc type and its nonzeros on each rank (collective).
    pub fn jacobian_storage(&self) -> Result<(&'static str, Vec<f64>)> {
        let jac = self.jac.as_ref().expect("Jacobian present");
        let mine = jac.nonzeros()?;
        let mut all = vec![0.0; self.comm.size() as usize];
        self.comm.all_gather_into(&mine, &mut all[..]);
        Ok((jac.kind(), all))
    }

    /// Smallest corner Jacobian over all cells (all ranks) for the local
    /// state `local`: structure cells at X + d, fluid cells on the step's
    /// configuration.
    pub(super) fn min_cell_jacobian(&self, local: &[f64]) -> f64 {
        let d = self.mesh.dim;
        let disp = &self.layout.fields[DISPLACEMENT];
        let theta = self.transient.as_ref().map_or(1.0, |t| t.theta);
        let mut mine = f64::INFINITY;
        // Corner coordinates of one cell (at most 8 corners in 3D).
        let mut x = [0.0; 24];
        for c in 0..self.mesh.n_cells() {
            let fluid = self.is_fluid[self.mesh.cell_region[c] as usize];
            let w = if fluid { theta } else { 1.0 };
            let nodes = self.mesh.cell(c);
            for (a, &n) in nodes.iter().enumerate() {
                for i in 0..d {
                    let k = disp.node_local[n] as usize + i;
                    let old = self.transient.as_ref().map_or(0.0, |t| t.old[k]);
                    x[a * d + i] = self.mesh.node(n)[i] + w * local[k] + (1.0 - w) * old;
                }
            }
            let mut corners: [&[f64]; 8] = [&[]; 8];
            for (corner, p) in corners.iter_mut().zip(x[..nodes.len() * d].chunks(d)) {
                *corner = p;
            }
            mine = mine.min(crate::mesh::corner_jacobian_min(d, &corners[..nodes.len()]));
        }
        let mut all = 0.0f64;
        self.comm.all_reduce_into(&mine, &mut all, SystemOperation::min());
        all
    }

    pub fn ksp_description(&self) -> Result<String> {
        Ok(self.snes.as_ref().expect("the FSI solver's SNES").description()?)
    }
}

/// The flow's boundary conditions of an FSI case: prescribed velocities,
/// do-nothing outflow, slip faces and the fixed (zero-displacement)
/// boundaries.
struct FlowConditions {
    velocity: Vec<VelocityBc>,
    outflow_tags: Vec<u32>,
    slip_faces: Vec<(usize, usize)>,
    fixed_tags: Vec<u32>,
}

fn flow_conditions(case: &LoadedCase, mesh: &LocalMesh) -> Result<FlowConditions> {
    let c = &case.case;
    let dim = mesh.dim;
    let file = case.file();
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
    Ok(FlowConditions {
        velocity: velocity_bcs,
        outflow_tags,
        slip_faces,
        fixed_tags,
    })
}

/// The Jacobian matrix and the SNES of the monolithic system under
/// `-fsi_`, with the defaults of the case's solver preset.
fn monolithic_solver(
    case: &LoadedCase,
    mesh: &LocalMesh,
    comm: &SimpleCommunicator,
    layout: &DofLayout,
    is_fluid: &[bool],
) -> Result<(SystemMatrix, Snes)> {
    let (c, dim) = (&case.case, mesh.dim);
    Options::insert_defaults(&c.solver.options)?;
    let outer_given = Options::has("-fsi_ksp_type")? || Options::has("-fsi_ksp_pc_side")?;
    if c.fsi.solver == FsiSolver::Fieldsplit && dim == 3 {
        Options::insert_defaults(FIELDSPLIT_OPTIONS_3D)?;
    }
    if chord_contraction(c) > 0.0 && c.fsi.solver == FsiSolver::Lu {
        // The kept Jacobian is always the factored one: one triangular
        // solve is the exact Newton-chord update.
        Options::insert_defaults(CHORD_OPTIONS)?;
    }
    Options::insert_defaults(if c.fsi.solver == FsiSolver::Fieldsplit {
        FIELDSPLIT_OPTIONS
    } else {
        DEFAULT_OPTIONS
    })?;
    if c.fsi.solver == FsiSolver::Fieldsplit && dim == 3 && !outer_given && Options::all_set(&APPLIED_ONCE)? {
        // Every block applied once: the preconditioner is one fixed linear
        // map, for which right-preconditioned GMRES is FGMRES with half the
        // vectors.
        Options::set("-fsi_ksp_type", Some("gmres"))?;
        Options::set("-fsi_ksp_pc_side", Some("right"))?;
    }
    let n = layout.n_owned;
    let jac = jacobian_matrix(mesh, comm, layout, is_fluid, &case.file())?;
    // The problem's own line search (Anderson acceleration, halving on
    // inverted cells; see `fsi_newton`) unless the options name another.
    Options::insert_defaults("-fsi_snes_linesearch_type shell")?;
    let tolerances = crate::physics::newton_tolerances(&c.solver, f64::MIN_POSITIVE);
    let mut snes = Snes::new(comm, "fsi_", n, tolerances)?;
    snes.set_jacobian(jac.matrix())?;
    // A kept factorisation that fails as a preconditioner is refactored
    // by the next iteration, not the end of the solve.
    snes.set_max_linear_solve_failures(c.solver.newton_max_iterations)?;
    snes.set_from_options()?;
    Ok((jac, snes))
}

/// The Jacobian with its nonzero pattern in place: in blocks (the
/// displacement, and the fluid's velocity and pressure nested) when the
/// preconditioner is a field split, else one AIJ matrix.
fn jacobian_matrix(
    mesh: &LocalMesh,
    comm: &SimpleCommunicator,
    layout: &DofLayout,
    is_fluid: &[bool],
    file: &str,
) -> Result<SystemMatrix> {
    let bad_option = |e| bad_option(file, e);
    // Displacement rows couple to velocity and pressure only on Γ (the
    // fluid's momentum rows join the structure's there); the fluid mesh's
    // rows hold the mesh-motion block alone.
    let on_structure = nodes_of_structure_cells(mesh, is_fluid);
    let couples =
        |f: usize, g: usize, _: u32, node: usize| f != DISPLACEMENT || g == DISPLACEMENT || on_structure[node];
    let mut jac = if Options::uses_block_matrix("fsi_", &["fieldsplit_fluid_"]).map_err(bad_option)? {
        let blocks = preallocate_blocks(mesh, layout, couples);
        let ncomp: Vec<usize> = layout.fields.iter().map(|f| f.ncomp).collect();
        let groups = [vec![DISPLACEMENT], vec![VELOCITY, PRESSURE]];
        let numbering = FieldNumbering::gather(comm, layout);
        // With -fsi_mat_nest_hypre, BoomerAMG's blocks are hypre's own
        // matrices: no copy of them (4 % less memory on the 3D block), but
        // hypre adds element matrices more slowly (30 % longer steps on 2
        // ranks; docs/fsi.md).
        let hypre = Options::flag("-fsi_mat_nest_hypre", false).map_err(bad_option)?;
        let amg = [
            hypre && Options::all_set(&[("-fsi_fieldsplit_displacement_pc_type", "hypre")])?,
            hypre && Options::all_set(&[("-fsi_fieldsplit_fluid_fieldsplit_velocity_pc_type", "hypre")])?,
            false,
        ];
        let blocks = BlockMatrix::new(comm, numbering, &blocks, (&ncomp, &amg), &groups)?;
        SystemMatrix::Blocks(Box::new(blocks))
    } else {
        let pre = preallocate_by_node(mesh, layout, couples);
        let n = layout.n_owned;
        SystemMatrix::Aij(crate::petsc::Matrix::aij(comm, n, n, &pre.diag, &pre.offdiag)?)
    };
    // The pattern in place, row by row in column order: the first
    // assembly of values then moves no entries (it costs 1.7 times a later
    // one otherwise).
    let (mut inserted, mut zeros) = (Ok(()), Vec::new());
    for_each_row_pattern(mesh, layout, couples, |rows, cols| {
        zeros.resize(rows.len() * cols.len(), 0.0);
        if inserted.is_ok() {
            inserted = jac.insert_pattern(rows, cols, &zeros);
        }
    });
    inserted?;
    jac.assemble()?;
    Ok(jac)
}

/// A PETSc option with a value the solver cannot use: bad input.
fn bad_option(file: &str, e: crate::petsc::PetscError) -> Error {
    Error::input(format!(
        "{file}: PETSc options: {}; fix it where it is given (after `--` on the command line, or [solver] options)",
        e.message
    ))
}

/// The local nodes of a structure cell, owned or halo: for an owned node
/// that covers every cell around it.
fn nodes_of_structure_cells(mesh: &LocalMesh, is_fluid: &[bool]) -> Vec<bool> {
    let mut on = vec![false; mesh.n_nodes()];
    let owned = (0..mesh.n_cells()).map(|c| (mesh.cell(c), mesh.cell_region[c]));
    let halo = (0..mesh.halo_region.len()).map(|h| (mesh.halo_cell(h), mesh.halo_region[h]));
    for (nodes, region) in owned.chain(halo) {
        if !is_fluid[region as usize] {
            for &n in nodes {
                on[n] = true;
            }
        }
    }
    on
}

/// The monolithic system's fields: displacement everywhere, velocity and
/// pressure on the fluid regions (those whose material has no law).
pub fn field_specs(case: &LoadedCase, dim: usize, regions: &[String]) -> Vec<crate::fem::FieldSpec> {
    let fluid: Vec<String> = regions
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
        spec("displacement", dim, vec![]),
        spec("velocity", dim, fluid.clone()),
        spec("pressure", 1, fluid),
    ]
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
