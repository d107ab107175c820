//! Incompressible Navier–Stokes in ALE form (paper eqs. 2–4), stabilised
//! equal-order Q1/Q1, on a mesh that may move with a prescribed motion:
//!
//! ```text
//!   ρ ∂u/∂t|_χ + ρ(c·∇)u − ∇·σ = f,   ∇·u = 0,   c = u − u_G,
//!   σ = −pI + 2μ ε(u)   (or −pI + μ∇u, the "laplacian" form)
//! ```
//!
//! One-step-θ in time (or steady), Newton with the exact Jacobian of every
//! term (automatic differentiation of the element residual, see
//! [`kernels`]). The linear solves run under the prefix `-fluid_`: GMRES
//! with a Schur-complement PCFIELDSPLIT over the fields `velocity` and
//! `pressure`: BoomerAMG on the velocity block and, on the Schur
//! complement, the pressure convection–diffusion preconditioner of [`pcd`]
//! (`-fluid_fieldsplit_pressure_pc_type shell`, the default). Alternatives
//! by options: SIMPLE-type (`..._schur_precondition selfp` with
//! `-fluid_fieldsplit_pressure_pc_type hypre`: BoomerAMG on
//! A11 − A10 diag(A00)⁻¹ A01), an assembled effective-viscosity pressure
//! mass plus the PSPG block (`..._schur_precondition user`, see
//! `schur_approximation`), and
//! `-fluid_pc_type lu -fluid_pc_factor_mat_solver_type mumps`.
//!
//! Boundary conditions by tag: `dirichlet` (velocity; no values = no-slip),
//! `slip` (zero normal velocity on axis-aligned boundaries), `neumann`
//! (traction; no values = do-nothing). Fluid forces on tagged boundaries
//! come from the residual at the boundary nodes (consistent with the
//! discrete equations, no velocity gradients differentiated).

mod assembly;
pub mod kernels;
pub mod pcd;

use super::Discrete;
use assembly::*;

use crate::case::{BoundaryKind, LoadedCase};
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::dual::{Dual, Scalar};
use crate::fem::sparsity::preallocate;
use crate::fem::{DofLayout, FaceQ1, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{Eval, GhostedVector, Int, Matrix, NonlinearProblem, Options, Snes, Vector};
pub use crate::physics::StepReport;
use kernels::{CellData, Coefficients, MAX_POINTS};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::cell::RefCell;
use std::rc::Rc;

pub const DEFAULT_OPTIONS: &str = "-fluid_ksp_type gmres -fluid_ksp_gmres_restart 300 \
-fluid_ksp_gmres_cgs_refinement_type refine_ifneeded -fluid_ksp_rtol 1e-8 \
-fluid_ksp_atol 1e-300 -fluid_ksp_max_it 3000 -fluid_pc_type fieldsplit -fluid_pc_fieldsplit_type schur \
-fluid_pc_fieldsplit_schur_fact_type upper -fluid_pc_fieldsplit_schur_precondition a11 \
-fluid_fieldsplit_velocity_ksp_type preonly -fluid_fieldsplit_velocity_pc_type hypre \
-fluid_fieldsplit_pressure_ksp_type preonly -fluid_fieldsplit_pressure_pc_type shell \
-fluid_pcd_laplace_ksp_type preonly -fluid_pcd_laplace_pc_type hypre \
-fluid_pcd_laplace_pc_hypre_boomeramg_coarsen_type HMIS -fluid_pcd_laplace_pc_hypre_boomeramg_interp_type ext+i \
-fluid_pcd_laplace_pc_hypre_boomeramg_strong_threshold 0.5 \
-fluid_pcd_mass_ksp_type preonly -fluid_pcd_mass_pc_type hypre";

#[derive(Debug, Clone, Copy, PartialEq)]
enum BcKind {
    Dirichlet,
    Neumann,
    Slip,
}

#[derive(Debug, Clone)]
struct Bc {
    tags: Vec<u32>,
    kind: BcKind,
    values: Vec<Expr>,
}

pub struct Fluid<'m> {
    mesh: &'m LocalMesh,
    comm: &'m SimpleCommunicator,
    pub layout: DofLayout,
    /// Per region: density, viscosity.
    density: Vec<f64>,
    viscosity: Vec<f64>,
    laplacian: bool,
    bcs: Vec<Bc>,
    /// Slip faces: (face, velocity component held at zero).
    slip_faces: Vec<(usize, usize)>,
    body_force: Vec<Expr>,
    motion: Option<Vec<Expr>>,
    jac: Matrix,
    /// The pressure field numbered as the rows of the pressure split.
    pressure: DofLayout,
    /// Assembled Schur approximation (with `..._schur_precondition user`).
    schur_pre: Option<Matrix>,
    schur_user: bool,
    /// The PCD Schur preconditioner (with `..._fieldsplit_pressure_pc_type shell`).
    pcd: Option<Rc<RefCell<pcd::Pcd>>>,
    pressure_pattern: crate::fem::sparsity::Preallocation,
    /// Newton (SNES, prefix `-fluid_`) with its linear solver; taken out of
    /// the solver while it solves.
    snes: Option<Snes>,
    ksp_configured: bool,
    /// The largest |J x| on the free rows so far (see `ROUND_OFF`).
    residual_scale: f64,
    /// Velocity and pressure at the new level (Newton iterate).
    pub state: GhostedVector,
    /// Local (owned + ghost) values of the old level.
    old: Vec<f64>,
    /// Node positions at the old and new level, the step's configuration
    /// x^{n+θ}, and the grid velocity, all local nodes (n × D).
    x_old: Vec<f64>,
    x_new: Vec<f64>,
    x_step: Vec<f64>,
    grid_velocity: Vec<f64>,
    dirichlet_rows: Vec<Int>,
    pub time: f64,
    pub dt: Option<f64>,
    pub theta: f64,
}

/// One solve's nonlinear problem for SNES: the fluid residual at the new
/// level (zero on Dirichlet rows, whose Jacobian rows are the identity).
struct FluidStep<'a, 'm> {
    fluid: &'a mut Fluid<'m>,
    t_new: f64,
    /// The values of the owned constrained rows at the new level.
    constrained: Vec<f64>,
}

impl NonlinearProblem for FluidStep<'_, '_> {
    fn residual(&mut self, x: &Vector, f: &mut Vector) -> std::result::Result<Eval, String> {
        let local = self.fluid.local_of(x, &self.constrained).map_err(|e| e.0)?;
        self.fluid.residual_at(&local, self.t_new, f).map_err(|e| e.0)?;
        let start = self.fluid.layout.rank_start;
        super::constraint_residual(f, x, &self.fluid.dirichlet_rows, &self.constrained, start).map_err(|e| e.0)?;
        Ok(Eval::Ok)
    }

    fn jacobian(&mut self, x: &Vector, _j: &mut Matrix) -> std::result::Result<Eval, String> {
        let local = self.fluid.local_of(x, &self.constrained).map_err(|e| e.0)?;
        self.fluid.jacobian_at(&local, self.t_new).map_err(|e| e.0)?;
        Ok(Eval::Ok)
    }

    fn absolute_tolerance(&self) -> Option<f64> {
        Some((ROUND_OFF * self.fluid.residual_scale).max(f64::MIN_POSITIVE))
    }
}

/// Relative round-off of the assembled residual against the size of its
/// terms (|J x| on the free rows): its absolute tolerance, so that a state
/// that is already exact (a uniform flow) converges.
const ROUND_OFF: f64 = 1e-13;

impl<'m> Fluid<'m> {
    /// `dt = None` for a steady problem.
    pub fn new(case: &LoadedCase, d: Discrete<'m>, dt: Option<f64>) -> Result<Self> {
        let Discrete { mesh, layout, comm } = d;
        let c = &case.case;
        let dim = mesh.dim;
        let file = case.file();
        let (mut density, mut viscosity) = (Vec::new(), Vec::new());
        for name in &mesh.regions {
            let m = &c.materials[name];
            density.push(m.density);
            viscosity.push(m.viscosity);
        }
        let exprs = |key: &str, list: &[String]| -> Result<Vec<Expr>> {
            list.iter()
                .enumerate()
                .map(|(j, v)| case.expr(&format!("{key}[{j}]"), v).map_err(Error::input))
                .collect()
        };
        let mut bcs = Vec::new();
        for (i, b) in c.boundary.iter().enumerate() {
            let kind = match b.kind {
                BoundaryKind::Dirichlet => BcKind::Dirichlet,
                BoundaryKind::Slip => BcKind::Slip,
                BoundaryKind::Neumann | BoundaryKind::Robin => BcKind::Neumann,
            };
            let values = if b.values.is_empty() {
                vec![Expr::constant(0.0); dim]
            } else if b.values.len() == dim && kind != BcKind::Slip {
                exprs(&format!("boundary[{i}].values"), &b.values)?
            } else {
                return Err(Error::input(format!(
                    "{file}: boundary[{i}].values: give {dim} components (velocity for dirichlet, traction for neumann; none for slip)"
                )));
            };
            let tags = crate::physics::tag_ids(mesh, &b.tags);
            bcs.push(Bc { tags, kind, values });
        }
        let slip_faces = slip_components(mesh, &bcs, &file)?;
        let body_force = exprs("fluid.body_force", &c.fluid.body_force)?;
        let motion = match &c.mesh_motion {
            Some(m) => Some(exprs("mesh_motion.displacement", &m.displacement)?),
            None => None,
        };
        Options::insert_defaults(&c.solver.options)?;
        Options::insert_defaults(DEFAULT_OPTIONS)?;
        let pre = preallocate(mesh, &layout, |_, _, _| true);
        let n = layout.n_owned;
        let jac = Matrix::aij(comm, n, n, &pre.diag, &pre.offdiag)?;
        let pressure = pcd::split_layout(mesh, &layout, 1, comm);
        let pp = preallocate(mesh, &pressure, |_, _, _| true);
        let np = pressure.n_owned;
        let schur_pre = Matrix::aij(comm, np, np, &pp.diag, &pp.offdiag)?;
        let tolerances = crate::physics::newton_tolerances(&c.solver, f64::MIN_POSITIVE);
        // The default line search: a secant search on |F|² (`l2`). The full
        // Newton step can diverge where the derivative of the stabilisation
        // parameters meets a large strong residual (e.g. a start from rest),
        // and there the Newton direction need not descend, which `bt`
        // cannot handle.
        Options::insert_defaults("-fluid_snes_linesearch_type l2")?;
        let mut snes = Snes::new(comm, "fluid_", n, tolerances)?;
        snes.set_jacobian(&jac)?;
        snes.set_from_options()?;
        let state = GhostedVector::new(comm, n, &layout.ghosts)?;
        let nn = mesh.n_nodes();
        let x0 = mesh.coords[..nn * dim].to_vec();
        let old = vec![0.0; layout.n_local()];
        let theta = if dt.is_some() { c.time.theta } else { 1.0 };
        let mut f = Fluid {
            mesh,
            comm,
            layout,
            density,
            viscosity,
            laplacian: c.fluid.viscous_form == crate::case::ViscousForm::Laplacian,
            bcs,
            slip_faces,
            body_force,
            motion,
            jac,
            pressure,
            schur_pre: Some(schur_pre),
            schur_user: false,
            pcd: None,
            pressure_pattern: pp,
            snes: Some(snes),
            ksp_configured: false,
            residual_scale: 0.0,
            state,
            old,
            x_old: x0.clone(),
            x_new: x0.clone(),
            x_step: x0,
            grid_velocity: vec![0.0; nn * dim],
            dirichlet_rows: Vec::new(),
            time: 0.0,
            dt,
            theta,
        };
        f.set_kinematics(0.0, None);
        f.x_old.clone_from(&f.x_new);
        f.dirichlet_rows = f.find_dirichlet_rows()?;
        let u0 = exprs("fluid.initial_velocity", &c.fluid.initial_velocity)?;
        let p0 = case
            .expr("fluid.initial_pressure", &c.fluid.initial_pressure)
            .map_err(Error::input)?;
        f.set_state(&u0, &p0, 0.0)?;
        Ok(f)
    }

    fn velocity_field(&self) -> &crate::fem::FieldDofs {
        &self.layout.fields[0]
    }

    fn pressure_field(&self) -> &crate::fem::FieldDofs {
        &self.layout.fields[1]
    }

    /// Owned values from expressions at the current positions, time `t`.
    fn set_state(&mut self, u: &[Expr], p: &Expr, t: f64) -> Result<()> {
        let d = self.mesh.dim;
        let (vel, pres) = (self.velocity_field().clone(), self.pressure_field().clone());
        let start = self.layout.rank_start;
        let (mesh, x) = (self.mesh, &self.x_new);
        self.state.vector_mut().write(|a| {
            for l in 0..mesh.n_owned_nodes {
                let xl = &x[l * d..(l + 1) * d];
                if vel.node_dof[l] >= 0 {
                    for i in 0..d {
                        a[vel.node_dof[l] as usize - start + i] = u.get(i).map_or(0.0, |e| e.eval(xl, t));
                    }
                }
                if pres.node_dof[l] >= 0 {
                    a[pres.node_dof[l] as usize - start] = p.eval(xl, t);
                }
            }
        })?;
        self.state.update_ghosts()?;
        self.state.read_local_into(&mut self.old)?;
        Ok(())
    }

    /// Positions at time `t`; with `dt`, the step's configuration and the
    /// grid velocity (position change over the step, so that a uniform flow
    /// stays uniform on any motion).
    fn set_kinematics(&mut self, t: f64, dt: Option<f64>) {
        let motion = self.motion.as_deref();
        super::prescribed_motion(
            self.mesh,
            motion,
            (t, dt),
            &self.x_old,
            &mut self.x_new,
            &mut self.grid_velocity,
        );
        for (k, xs) in self.x_step.iter_mut().enumerate() {
            *xs = self.theta * self.x_new[k] + (1.0 - self.theta) * self.x_old[k];
        }
    }

    /// (global dofs, values) of the velocity constraints on this rank's faces
    /// at time `t` (slip first, so that a Dirichlet value wins at corners).
    fn dirichlet_entries(&self, t: f64) -> (Vec<Int>, Vec<f64>) {
        let d = self.mesh.dim;
        let vel = self.velocity_field();
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        for &(f, comp) in &self.slip_faces {
            for &n in self.mesh.face(f) {
                idx.push(vel.node_dof[n] + comp as Int);
                val.push(0.0);
            }
        }
        for b in self.bcs.iter().filter(|b| b.kind == BcKind::Dirichlet) {
            for f in 0..self.mesh.n_faces() {
                if b.tags.contains(&self.mesh.face_tag[f]) {
                    for &n in self.mesh.face(f) {
                        let x = &self.x_new[n * d..(n + 1) * d];
                        for i in 0..d {
                            idx.push(vel.node_dof[n] + i as Int);
                            val.push(b.values[i].eval(x, t));
                        }
                    }
                }
            }
        }
        (idx, val)
    }

    fn find_dirichlet_rows(&self) -> Result<Vec<Int>> {
        let (idx, _) = self.dirichlet_entries(0.0);
        super::owned_rows_among(self.comm, &self.layout, &idx)
    }

    /// Stop if the moved mesh has an inverted cell (all ranks agree).
    fn check_cells(&self, t: f64) -> Result<()> {
        let d = self.mesh.dim;
        let mut mine = f64::INFINITY;
        for c in 0..self.mesh.n_cells() {
            let corners: Vec<&[f64]> = self
                .mesh
                .cell(c)
                .iter()
                .map(|&n| &self.x_new[n * d..(n + 1) * d])
                .collect();
            mine = mine.min(crate::mesh::corner_jacobian_min(d, &corners));
        }
        let mut all = 0.0f64;
        self.comm.all_reduce_into(&mine, &mut all, SystemOperation::min());
        if all <= 0.0 {
            return Err(Error::runtime(format!(
                "fluid: a cell is inverted at t = {t:.6e} (corner Jacobian {all:.3e}); the mesh motion is too large"
            )));
        }
        Ok(())
    }

    /// The state between two steps (local values of the layout).
    pub fn local_state(&self) -> Result<Vec<f64>> {
        let mut v = Vec::new();
        self.state.read_local_into(&mut v)?;
        Ok(v)
    }

    /// Continue at `time` from a [`Fluid::local_state`], as if the steps
    /// before had just been taken.
    pub fn resume(&mut self, local: &[f64], time: f64) -> Result<()> {
        let n = self.layout.n_owned;
        self.state.vector_mut().write(|v| v.copy_from_slice(&local[..n]))?;
        self.state.update_ghosts()?;
        self.state.read_local_into(&mut self.old)?;
        self.time = time;
        self.set_kinematics(time, None);
        Ok(())
    }

    /// Steady solve (Newton from the current state).
    pub fn solve_steady(&mut self) -> Result<StepReport> {
        self.newton(0.0)
    }

    /// Advance one time step.
    pub fn step(&mut self) -> Result<StepReport> {
        let dt = self.dt.expect("a transient fluid has a time step");
        self.state.read_local_into(&mut self.old)?;
        self.x_old.clone_from(&self.x_new);
        let t_new = self.time + dt;
        self.set_kinematics(t_new, Some(dt));
        if self.moves() {
            self.check_cells(t_new)?;
        }
        let report = self.newton(t_new)?;
        self.time = t_new;
        Ok(report)
    }

    fn newton(&mut self, t_new: f64) -> Result<StepReport> {
        // Lift the Dirichlet values of the new level into the iterate; the
        // Newton updates are zero on those rows.
        let (idx, val) = self.dirichlet_entries(t_new);
        self.state.vector_mut().set_values(&idx, &val)?;
        self.state.vector_mut().assemble()?;
        self.state.update_ghosts()?;
        let mut snes = self.snes.take().expect("the fluid's SNES");
        let configured = self.configure_ksp(&mut snes, t_new);
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.state.vector())?;
        let solved = configured.map_err(|e| e.0).and_then(|_| {
            let constrained = super::owned_values_of(&self.dirichlet_rows, &idx, &val);
            let mut problem = FluidStep {
                fluid: self,
                t_new,
                constrained,
            };
            snes.solve(&mut problem, &mut x)
        });
        self.snes = Some(snes);
        let outcome = solved.map_err(Error::runtime)?;
        self.state.vector_mut().copy_from(&x)?;
        self.state.update_ghosts()?;
        if !outcome.converged() {
            return Err(Error::runtime(
                outcome.failure(&format!("fluid: the nonlinear solve at t = {t_new:.6e}")),
            ));
        }
        Ok(StepReport::of_solve(outcome))
    }

    /// The Jacobian at the current state against central differences of
    /// the residual, per block of velocity and pressure (tiny meshes only).
    pub fn jacobian_blocks(
        &mut self,
        case: &crate::case::Case,
    ) -> Result<Vec<crate::petsc::jacobian_check::BlockError>> {
        let blocks = super::owned_blocks(self.mesh, &self.layout, &["velocity", "pressure"], |f, _| f);
        let perturb = super::jacobian_perturbation(case, &blocks.names)?;
        let (idx, val) = self.dirichlet_entries(self.time);
        let constrained = super::owned_values_of(&self.dirichlet_rows, &idx, &val);
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.state.vector())?;
        let comm = self.comm;
        let mut j = self.jac.alias();
        let t_new = self.time;
        let mut step = FluidStep {
            fluid: self,
            t_new,
            constrained,
        };
        crate::petsc::jacobian_check::check_blocks(comm, &mut step, &x, &mut j, &blocks, perturb)
            .map_err(Error::runtime)
    }

    /// The residual at the local values `local` (zero on Dirichlet rows).
    fn residual_at(&mut self, local: &[f64], t_new: f64, f: &mut Vector) -> Result<()> {
        let r = by_dim!(self.mesh.dim, assemble(self, local, t_new, false); 2, 12; 4, 32)?;
        let rv = self.local_to_global(&r)?;
        f.copy_from(&rv)?;
        super::zero_rows(f, &self.dirichlet_rows, self.layout.rank_start)
    }

    /// The Jacobian at `local` (identity rows and columns for Dirichlet
    /// dofs), the Schur approximation when the solver uses it, and the PCD
    /// operators.
    fn jacobian_at(&mut self, local: &[f64], t_new: f64) -> Result<()> {
        self.jac.zero_entries()?;
        by_dim!(self.mesh.dim, assemble(self, local, t_new, true); 2, 12; 4, 32)?;
        self.jac.assemble()?;
        let n = self.layout.n_owned;
        let mut jx = Vector::new(self.comm, n)?;
        self.jac.mult(self.state.vector(), &mut jx)?;
        super::zero_rows(&mut jx, &self.dirichlet_rows, self.layout.rank_start)?;
        self.residual_scale = self.residual_scale.max(jx.norm2()?);
        let (zero, mut b) = (Vector::new(self.comm, n)?, Vector::new(self.comm, n)?);
        self.jac.zero_rows_columns(&self.dirichlet_rows, 1.0, &zero, &mut b)?;
        if self.schur_user {
            let mut sp = self.schur_pre.take().expect("built with the solver");
            sp.zero_entries()?;
            let assembled = by_dim!(self.mesh.dim, schur_approximation(self, local, &mut sp); 2, 12; 4, 32);
            sp.assemble()?;
            self.schur_pre = Some(sp);
            assembled?;
        }
        if let Some(pcd) = &self.pcd {
            let wind = self.wind(local);
            let state = pcd::PcdState {
                density: &self.density,
                viscosity: &self.viscosity,
                positions: &self.x_step,
                wind: &wind,
                dt: self.dt,
                theta: self.theta,
                moved: self.moves(),
            };
            pcd.borrow_mut().update(self.mesh, &state)?;
        }
        Ok(())
    }

    /// The local values of the iterate `x` with the constrained values `g`
    /// (also put into the state).
    fn local_of(&mut self, x: &Vector, g: &[f64]) -> Result<Vec<f64>> {
        self.state.vector_mut().copy_from(x)?;
        super::impose_rows(self.state.vector_mut(), &self.dirichlet_rows, g, self.layout.rank_start)?;
        self.state.update_ghosts()?;
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        Ok(local)
    }

    /// The field splits, the Schur preconditioner and the PCD shell, once,
    /// before the first solve: they need an assembled operator, so the
    /// Jacobian of the first iterate is assembled here.
    fn configure_ksp(&mut self, snes: &mut Snes, t_new: f64) -> Result<()> {
        if self.ksp_configured {
            return Ok(());
        }
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        self.jacobian_at(&local, t_new)?;
        if !self.schur_user {
            let mut sp = self.schur_pre.take().expect("built with the solver");
            sp.zero_entries()?;
            let assembled = by_dim!(self.mesh.dim, schur_approximation(self, &local, &mut sp); 2, 12; 4, 32);
            sp.assemble()?;
            self.schur_pre = Some(sp);
            assembled?;
        }
        let ksp = snes.ksp();
        ksp.set_operators(&self.jac, &self.jac)?;
        ksp.set_from_options()?;
        if ksp.uses_fieldsplit()? {
            let d = self.mesh.dim;
            let vel = self.velocity_field().owned_indices();
            let pres = self.pressure_field().owned_indices();
            ksp.field_split(("velocity", &vel, d), self.comm)?;
            ksp.field_split(("pressure", &pres, 1), self.comm)?;
            let sp = self.schur_pre.as_ref().expect("built with the solver");
            self.schur_user = ksp.use_schur_preconditioner(sp)?;
            if ksp.schur_shell_requested(&[])? {
                let tags = |kind: BcKind| -> Vec<u32> {
                    let of_kind = self.bcs.iter().filter(|b| b.kind == kind);
                    of_kind.flat_map(|b| b.tags.iter().copied()).collect()
                };
                let setup = pcd::PcdSetup {
                    mesh: self.mesh,
                    comm: self.comm,
                    pressure: &self.pressure,
                    pattern: &self.pressure_pattern,
                    outflow_tags: tags(BcKind::Neumann),
                    inflow_tags: tags(BcKind::Dirichlet),
                    prefix: "fluid_pcd_",
                };
                let pcd = Rc::new(RefCell::new(pcd::Pcd::new(&setup)?));
                ksp.set_schur_shell(&[], pcd.clone())?;
                self.pcd = Some(pcd);
            }
        }
        self.ksp_configured = true;
        Ok(())
    }

    /// c = u − u_G at every local node (n × D) of the local vector `local`.
    fn wind(&self, local: &[f64]) -> Vec<f64> {
        let d = self.mesh.dim;
        let vel = self.velocity_field();
        let mut c = vec![0.0; self.mesh.n_nodes() * d];
        for n in 0..self.mesh.n_nodes() {
            if vel.node_local[n] >= 0 {
                for i in 0..d {
                    c[n * d + i] = local[vel.node_local[n] as usize + i] - self.grid_velocity[n * d + i];
                }
            }
        }
        c
    }

    fn local_to_global(&self, local: &[f64]) -> Result<Vector> {
        super::local_to_global(self.comm, &self.layout, local)
    }

    /// Fluid force on the boundaries `tags` (force on the body: minus the
    /// residual of the momentum equations summed over their nodes), all ranks.
    pub fn force(&mut self, tags: &[String]) -> Result<Vec<f64>> {
        let d = self.mesh.dim;
        let ids = crate::physics::tag_ids(self.mesh, tags);
        let mut on = vec![false; self.mesh.n_owned_nodes];
        for f in 0..self.mesh.n_faces() {
            if ids.contains(&self.mesh.face_tag[f]) {
                for &n in self.mesh.face(f) {
                    if n < self.mesh.n_owned_nodes {
                        on[n] = true;
                    }
                }
            }
        }
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let r = by_dim!(d, assemble(self, &local, self.time, false); 2, 12; 4, 32)?;
        let rv = self.local_to_global(&r)?;
        super::reaction_force(self.comm, &rv, (self.velocity_field(), self.layout.rank_start), &on, d)
    }

    /// Velocity (node-major) and pressure at the owned nodes.
    pub fn owned_values(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let d = self.mesh.dim;
        let (vel, pres) = (self.velocity_field(), self.pressure_field());
        let no = self.mesh.n_owned_nodes;
        let (mut u, mut p) = (vec![0.0; no * d], vec![0.0; no]);
        for l in 0..no {
            if vel.node_local[l] >= 0 {
                for i in 0..d {
                    u[l * d + i] = local[vel.node_local[l] as usize + i];
                }
            }
            if pres.node_local[l] >= 0 {
                p[l] = local[pres.node_local[l] as usize];
            }
        }
        Ok((u, p))
    }

    /// Owned node coordinates of the current configuration.
    pub fn owned_coordinates(&self) -> Vec<f64> {
        self.x_new[..self.mesh.n_owned_nodes * self.mesh.dim].to_vec()
    }

    pub fn moves(&self) -> bool {
        self.motion.is_some()
    }

    /// Pressure at the mesh node closest to `point`, and that node's distance.
    pub fn pressure_at(&self, point: &[f64]) -> Result<(f64, f64)> {
        let (_, p) = self.owned_values()?;
        let coords = self.owned_coordinates();
        let (v, dist) = super::nearest_node_value(self.comm, self.mesh.dim, &coords, &p, 1, point);
        Ok((v[0], dist))
    }

    /// L2 norms of the velocity and pressure errors against exact solutions
    /// at the current time and configuration.
    pub fn errors(&self, exact_u: &[Expr], exact_p: Option<&Expr>) -> Result<(f64, f64)> {
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let (eu, ep) = by_dim!(self.mesh.dim, error_integrals(self, &local, exact_u, exact_p); 2, 12; 4, 32);
        let (mut gu, mut gp) = (0.0f64, 0.0f64);
        self.comm.all_reduce_into(&eu, &mut gu, SystemOperation::sum());
        self.comm.all_reduce_into(&ep, &mut gp, SystemOperation::sum());
        Ok((gu.sqrt(), gp.sqrt()))
    }

    /// Largest nodal |u_h − u| against an exact velocity (all ranks).
    pub fn max_nodal_velocity_error(&self, exact_u: &[Expr]) -> Result<f64> {
        let (u, _) = self.owned_values()?;
        let d = self.mesh.dim;
        let coords = self.owned_coordinates();
        let mut mine = 0.0f64;
        for (n, un) in u.chunks(d).enumerate() {
            let x = &coords[n * d..(n + 1) * d];
            for (i, e) in exact_u.iter().enumerate() {
                mine = mine.max((un[i] - e.eval(x, self.time)).abs());
            }
        }
        let mut all = 0.0f64;
        self.comm.all_reduce_into(&mine, &mut all, SystemOperation::max());
        Ok(all)
    }

    pub fn ksp_description(&self) -> Result<String> {
        Ok(self.snes.as_ref().expect("the fluid's SNES").description()?)
    }
}
