//! The biofilm as a hyperelastic solid (paper eq. 1), total Lagrangian,
//! quasi-static (load steps) or dynamic (one-step-θ); the static problem:
//!
//! ```text
//!   −∇₀·(F S) = ρ b   in Ω₀,   d = d̄ on Γ_D,   P N = t̄ on Γ_N
//! ```
//!
//! with F = I + ∇₀d and S from [`crate::physics::materials::Law`]. Newton
//! with the consistent tangent over load increments; the linear solves run
//! under the options prefix `-solid_` (GMRES + GAMG with the rigid-body
//! near-null space by default; `-solid_pc_type lu` for a direct solve).
//!
//! Files: [`kernels`] (element residual, tangent, energy and mass), `step`
//! (the problems SNES solves: a load step, a dynamic step), this file
//! (set-up, assembly, probes and energies).

use super::Discrete;
use crate::case::LoadedCase;
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::sparsity::preallocate;
use crate::fem::{DofLayout, FaceQ1, FieldDofs, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{Eval, GhostedVector, Int, Matrix, NonlinearProblem, NullSpace, Options, Snes, Vector};
use crate::physics::materials::Law;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// GMRES with right preconditioning, so that the tolerance bounds the true
/// residual (Newton's residual cannot fall below what the linear solves
/// leave).
pub const DEFAULT_OPTIONS: &str = "-solid_ksp_type gmres -solid_ksp_gmres_restart 200 -solid_pc_type gamg \
-solid_ksp_pc_side right -solid_ksp_rtol 1e-12 -solid_ksp_atol 1e-300 -solid_ksp_max_it 2000";

/// Transient runs: GAMG builds its interpolation afresh at every set-up
/// (PETSc keeps the first one by default), so that every solve depends on
/// its matrix alone and a run continued from a checkpoint repeats the
/// uninterrupted one exactly. It costs time (2.4x on the cantilever case);
/// `-solid_pc_gamg_reuse_interpolation true` trades exact restarts for it.
pub mod kernels;
mod step;

pub use kernels::{cell_energy, consistent_mass, consistent_mass_into, scalar_mass_into};
use step::*;

pub const DYNAMIC_OPTIONS: &str = "-solid_pc_gamg_reuse_interpolation false";

/// State of a transient (elastodynamic) run: one-step-θ on displacement and
/// velocity, d' = v, M v' = f_ext − f_int(d), both θ-weighted.
pub struct Dynamics {
    pub dt: f64,
    pub theta: f64,
    /// Consistent mass matrix ∫ ρ N_a N_b δ_ik (constant: total Lagrangian).
    mass: Matrix,
    d_old: Vector,
    pub v: Vector,
    /// f_int − f_ext at the old level.
    r_old: Vector,
}

impl Dynamics {
    /// a (d − dⁿ) + b vⁿ, the θ-scheme's rates of a displacement `d`: the
    /// new velocity with (a, b) = (1/(θΔt), −(1 − θ)/θ), the acceleration
    /// with (1/(θΔt²), −1/(θΔt)).
    fn rate(&self, comm: &SimpleCommunicator, d: &Vector, (a, b): (f64, f64)) -> Result<Vector> {
        let mut r = Vector::new(comm, d.local_size()?)?;
        r.copy_from(d)?;
        r.axpy(-1.0, &self.d_old)?;
        r.scale(a)?;
        r.axpy(b, &self.v)?;
        Ok(r)
    }
}

#[derive(Debug, Clone)]
struct Bc {
    tags: Vec<u32>,
    dirichlet: bool,
    values: Vec<Expr>,
}

pub struct Solid<'m> {
    mesh: &'m LocalMesh,
    comm: &'m SimpleCommunicator,
    pub layout: DofLayout,
    laws: Vec<Law>,
    density: Vec<f64>,
    gravity: Vec<f64>,
    bcs: Vec<Bc>,
    jac: Matrix,
    /// Newton (SNES, prefix `-solid_`) with its linear solver; taken out of
    /// the solver while it solves.
    snes: Option<Snes>,
    /// The largest size of the element forces so far (sqrt of the sum over
    /// cells of |r_e|²): the terms that cancel in the assembled residual,
    /// whose round-off is its absolute tolerance.
    force_scale: f64,
    /// Σ |r_e|² over this rank's cells of the last assembly.
    element_terms2: f64,
    _near_null: NullSpace,
    pub u: GhostedVector,
    dirichlet_rows: Vec<Int>,
    pre: crate::fem::sparsity::Preallocation,
    pub dynamics: Option<Dynamics>,
}

/// What one load step did.
#[derive(Debug, Clone, Default)]
pub struct LoadStep {
    pub factor: f64,
    pub solve: crate::physics::StepReport,
}

impl<'m> Solid<'m> {
    pub fn new(case: &LoadedCase, d: Discrete<'m>) -> Result<Self> {
        let Discrete { mesh, layout, comm } = d;
        let c = &case.case;
        let dim = mesh.dim;
        let mut laws = Vec::new();
        let mut density = Vec::new();
        for name in &mesh.regions {
            let m = &c.materials[name];
            laws.push(Law::of_material(m));
            density.push(m.density);
        }
        let mut gravity = c.solid.gravity.clone();
        if gravity.is_empty() {
            gravity = vec![0.0; dim];
        }
        if gravity.len() != dim {
            return Err(Error::input(format!(
                "{}: solid.gravity: the mesh is {dim}D; give {dim} components",
                case.file()
            )));
        }
        let mut bcs = Vec::new();
        for (i, b) in c.boundary.iter().enumerate() {
            let values = if b.values.is_empty() {
                vec![Expr::constant(0.0); dim]
            } else if b.values.len() == dim {
                b.values
                    .iter()
                    .enumerate()
                    .map(|(j, v)| case.expr(&format!("boundary[{i}].values[{j}]"), v))
                    .collect::<std::result::Result<_, _>>()?
            } else {
                return Err(Error::input(format!(
                    "{}: boundary[{i}].values: the mesh is {dim}D; give {dim} components",
                    case.file()
                )));
            };
            let tags = crate::physics::tag_ids(mesh, &b.tags);
            bcs.push(Bc {
                tags,
                dirichlet: b.kind == crate::case::BoundaryKind::Dirichlet,
                values,
            });
        }
        Options::insert_defaults(&c.solver.options)?;
        Options::insert_defaults(DEFAULT_OPTIONS)?;
        let pre = preallocate(mesh, &layout, |_, _, _| true);
        let n = layout.n_owned;
        let pre_copy = crate::fem::sparsity::Preallocation {
            diag: pre.diag.clone(),
            offdiag: pre.offdiag.clone(),
        };
        let mut jac = Matrix::aij(comm, n, n, &pre.diag, &pre.offdiag)?;
        jac.set_block_size(dim)?;
        let near_null = super::rigid_body_modes(comm, mesh, &layout)?;
        jac.set_near_null_space(&near_null)?;
        let tolerances = crate::physics::newton_tolerances(&c.solver, f64::MIN_POSITIVE);
        let mut snes = Snes::new(comm, "solid_", n, tolerances)?;
        snes.set_jacobian(&jac)?;
        snes.set_from_options()?;
        let u = GhostedVector::new(comm, n, &layout.ghosts)?;
        let mut s = Solid {
            mesh,
            comm,
            layout,
            laws,
            density,
            gravity,
            bcs,
            jac,
            snes: Some(snes),
            force_scale: 0.0,
            element_terms2: 0.0,
            _near_null: near_null,
            u,
            dirichlet_rows: Vec::new(),
            pre: pre_copy,
            dynamics: None,
        };
        s.dirichlet_rows = s.find_dirichlet_rows()?;
        Ok(s)
    }

    fn field(&self) -> &FieldDofs {
        &self.layout.fields[0]
    }

    fn find_dirichlet_rows(&self) -> Result<Vec<Int>> {
        let (idx, _) = self.dirichlet_entries(1.0);
        super::owned_rows_among(self.comm, &self.layout, &idx)
    }

    /// (global dofs, values × factor) of the Dirichlet conditions on this rank's faces.
    fn dirichlet_entries(&self, factor: f64) -> (Vec<Int>, Vec<f64>) {
        let d = self.mesh.dim;
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        for b in self.bcs.iter().filter(|b| b.dirichlet) {
            for f in 0..self.mesh.n_faces() {
                if b.tags.contains(&self.mesh.face_tag[f]) {
                    for &n in self.mesh.face(f) {
                        for i in 0..d {
                            idx.push(self.field().node_dof[n] + i as Int);
                            val.push(factor * b.values[i].eval(self.mesh.node(n), 0.0));
                        }
                    }
                }
            }
        }
        (idx, val)
    }

    /// What a checkpoint keeps of a transient run: displacement, velocity
    /// and the old level's f_int − f_ext (owned dof arrays).
    pub fn dynamic_state(&self) -> Result<[Vec<f64>; 3]> {
        let dy = self.dynamics.as_ref().expect("a transient solid run");
        Ok([
            self.u.vector().read(|v| v.to_vec())?,
            dy.v.read(|v| v.to_vec())?,
            dy.r_old.read(|v| v.to_vec())?,
        ])
    }

    /// Continue a transient run (after [`Solid::start_dynamics`]) from a
    /// [`Solid::dynamic_state`].
    pub fn resume_dynamics(&mut self, state: &[Vec<f64>; 3]) -> Result<()> {
        self.u.vector_mut().write(|v| v.copy_from_slice(&state[0]))?;
        self.u.update_ghosts()?;
        let dy = self.dynamics.as_mut().expect("a transient solid run");
        dy.d_old.write(|v| v.copy_from_slice(&state[0]))?;
        dy.v.write(|v| v.copy_from_slice(&state[1]))?;
        dy.r_old.write(|v| v.copy_from_slice(&state[2]))?;
        Ok(())
    }

    /// Start a transient run from rest displacement with nodal velocity
    /// `v0(X)` (Dirichlet dofs keep zero velocity).
    pub fn start_dynamics(&mut self, dt: f64, theta: f64, v0: &[Expr]) -> Result<()> {
        let n = self.layout.n_owned;
        let d = self.mesh.dim;
        let mut mass = Matrix::aij(self.comm, n, n, &self.pre.diag, &self.pre.offdiag)?;
        by_dim!(d, assemble_mass(self, &mut mass); 2; 4)?;
        mass.assemble()?;
        let mut v = Vector::new(self.comm, n)?;
        let field = self.field().clone();
        let start = self.layout.rank_start;
        let mesh = self.mesh;
        v.write(|a| {
            for l in 0..mesh.n_owned_nodes {
                for i in 0..d {
                    a[field.node_dof[l] as usize - start + i] = v0[i].eval(mesh.node(l), 0.0);
                }
            }
        })?;
        self.zero_dirichlet(&mut v)?;
        let mut d_old = Vector::new(self.comm, n)?;
        d_old.copy_from(self.u.vector())?;
        let mut local = Vec::new();
        self.u.read_local_into(&mut local)?;
        let (r, _) = by_dim!(d, assemble(self, &local, 1.0, false); 2; 4)?;
        let r_old = self.local_to_global(&r)?;
        Options::insert_defaults(DYNAMIC_OPTIONS)?;
        self.snes.as_mut().expect("the solid's SNES").set_from_options()?;
        self.dynamics = Some(Dynamics {
            dt,
            theta,
            mass,
            d_old,
            v,
            r_old,
        });
        Ok(())
    }

    /// Advance one time step (Newton on the new displacement).
    pub fn step_dynamic(&mut self) -> Result<LoadStep> {
        let (idx, val) = self.dirichlet_entries(1.0);
        let mut problem = DynamicStep {
            constrained: super::owned_values_of(&self.dirichlet_rows, &idx, &val),
            floor: self.force_scale * ROUND_OFF,
            last: None,
        };
        let outcome = self.solve_with(&mut problem, "the time step")?;
        // Converged: new velocity, old level for the next step.
        let mut local = Vec::new();
        self.u.read_local_into(&mut local)?;
        let last = problem.last.take();
        let reusable = super::on_every_rank(self.comm, matches!(&last, Some((x, _)) if *x == local));
        let r_new = match last {
            Some((_, r)) if reusable => r,
            _ => match self.internal_residual(&local, 1.0, false)? {
                Ok(r) => r,
                Err(why) => return Err(Error::runtime(format!("solid: {why}; reduce dt"))),
            },
        };
        let dy = self.dynamics.as_mut().expect("dynamics");
        let (dt, theta) = (dy.dt, dy.theta);
        dy.v = dy.rate(self.comm, self.u.vector(), (1.0 / (theta * dt), -(1.0 - theta) / theta))?;
        dy.d_old.copy_from(self.u.vector())?;
        dy.r_old = r_new;
        Ok(outcome)
    }

    /// Newton (SNES) on `problem` from the current displacement; the
    /// displacement is its solution. `what` names the solve in errors.
    fn solve_with(&mut self, problem: &mut dyn SolidStep, what: &str) -> Result<LoadStep> {
        let mut snes = self.snes.take().expect("the solid's SNES");
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.u.vector())?;
        let solved = snes.solve(
            &mut SolidProblem {
                solid: self,
                step: problem,
            },
            &mut x,
        );
        self.snes = Some(snes);
        let outcome = solved.map_err(Error::runtime)?;
        // The solution holds its constrained values exactly (the solve
        // meets them to its tolerance only).
        self.local_of(&x, problem.constrained())?;
        if !outcome.converged() {
            return Err(Error::runtime(
                outcome.failure(&format!("solid: the nonlinear solve of {what}")),
            ));
        }
        Ok(LoadStep {
            factor: 1.0,
            solve: crate::physics::StepReport::of_solve(outcome),
        })
    }

    /// The displacement `x` (with the values `g` on the constrained rows,
    /// if given) in the ghosted state; its local values.
    fn local_of(&mut self, x: &Vector, g: Option<&[f64]>) -> Result<Vec<f64>> {
        self.u.vector_mut().copy_from(x)?;
        if let Some(g) = g {
            super::impose_rows(self.u.vector_mut(), &self.dirichlet_rows, g, self.layout.rank_start)?;
        }
        self.u.update_ghosts()?;
        let mut local = Vec::new();
        self.u.read_local_into(&mut local)?;
        Ok(local)
    }

    /// f_int − f_ext at `local` (global), or the element that inverted.
    fn internal_residual(
        &mut self,
        local: &[f64],
        factor: f64,
        jacobian: bool,
    ) -> Result<std::result::Result<Vector, String>> {
        let (r, min_j) = by_dim!(self.mesh.dim, assemble(self, local, factor, jacobian); 2; 4)?;
        let mut mj = 0.0f64;
        self.comm.all_reduce_into(&min_j, &mut mj, SystemOperation::min());
        let mut terms2 = 0.0f64;
        self.comm
            .all_reduce_into(&self.element_terms2, &mut terms2, SystemOperation::sum());
        self.force_scale = self.force_scale.max(terms2.sqrt());
        if mj <= 0.0 {
            return Ok(Err(format!("an element inverted (det F = {mj:.3e})")));
        }
        Ok(Ok(self.local_to_global(&r)?))
    }

    /// (kinetic ½ vᵀMv, strain ∫W) of the current state (all ranks).
    pub fn energy(&self) -> Result<(f64, f64)> {
        let mut local = Vec::new();
        self.u.read_local_into(&mut local)?;
        let strain_local = by_dim!(self.mesh.dim, strain_energy(self, &local); 2; 4);
        let mut strain = 0.0f64;
        self.comm
            .all_reduce_into(&strain_local, &mut strain, SystemOperation::sum());
        let kinetic = match &self.dynamics {
            Some(dy) => {
                let mut mv = Vector::new(self.comm, self.layout.n_owned)?;
                dy.mass.mult(&dy.v, &mut mv)?;
                let dot: f64 = mv.read(|a| dy.v.read(|b| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()))??;
                let mut g = 0.0f64;
                self.comm.all_reduce_into(&dot, &mut g, SystemOperation::sum());
                0.5 * g
            }
            None => 0.0,
        };
        Ok((kinetic, strain))
    }

    /// The Jacobian at the current state (of the time step just taken, or
    /// at full load) against central differences of the residual (tiny
    /// meshes only).
    pub fn jacobian_blocks(
        &mut self,
        case: &crate::case::Case,
    ) -> Result<Vec<crate::petsc::jacobian_check::BlockError>> {
        let blocks = super::owned_blocks(self.mesh, &self.layout, &["displacement"], |_, _| 0);
        let perturb = super::jacobian_perturbation(case, &blocks.names)?;
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.u.vector())?;
        let comm = self.comm;
        let mut j = self.jac.alias();
        let mut step: Box<dyn SolidStep> = if self.dynamics.is_some() {
            let (idx, val) = self.dirichlet_entries(1.0);
            Box::new(DynamicStep {
                constrained: super::owned_values_of(&self.dirichlet_rows, &idx, &val),
                floor: 0.0,
                last: None,
            })
        } else {
            let (idx, val) = self.dirichlet_entries(1.0);
            let mut target = Vector::new(self.comm, self.layout.n_owned)?;
            target.set_all(0.0)?;
            target.set_values(&idx, &val)?;
            target.assemble()?;
            Box::new(StaticStep {
                factor: 1.0,
                target,
                floor: 0.0,
            })
        };
        let mut problem = SolidProblem {
            solid: self,
            step: &mut *step,
        };
        crate::petsc::jacobian_check::check_blocks(comm, &mut problem, &x, &mut j, &blocks, perturb)
            .map_err(Error::runtime)
    }

    /// Newton at load factor `factor`: the Dirichlet rows' residual is the
    /// distance to their new values, so the first update carries the
    /// increment and (through the Jacobian's coupling) spreads it smoothly
    /// into the interior.
    pub fn load_step(&mut self, factor: f64) -> Result<LoadStep> {
        let (idx, val) = self.dirichlet_entries(factor);
        let mut target = Vector::new(self.comm, self.layout.n_owned)?;
        target.set_all(0.0)?;
        target.set_values(&idx, &val)?;
        target.assemble()?;
        let mut problem = StaticStep {
            factor,
            target,
            floor: self.force_scale * ROUND_OFF,
        };
        let mut step = self.solve_with(&mut problem, &format!("load factor {factor}"))?;
        step.factor = factor;
        Ok(step)
    }

    fn zero_dirichlet(&self, v: &mut Vector) -> Result<()> {
        super::zero_rows(v, &self.dirichlet_rows, self.layout.rank_start)
    }

    fn local_to_global(&self, local: &[f64]) -> Result<Vector> {
        super::local_to_global(self.comm, &self.layout, local)
    }

    /// Displacement at the owned nodes (node-major, D components).
    pub fn owned_node_values(&self) -> Result<Vec<f64>> {
        let mut local = Vec::new();
        self.u.read_local_into(&mut local)?;
        let d = self.mesh.dim;
        let f = self.field();
        let mut out = vec![0.0; self.mesh.n_owned_nodes * d];
        for n in 0..self.mesh.n_owned_nodes {
            if f.node_local[n] >= 0 {
                for i in 0..d {
                    out[n * d + i] = local[f.node_local[n] as usize + i];
                }
            }
        }
        Ok(out)
    }

    /// Displacement at the mesh node closest to `point` (all ranks agree).
    pub fn probe(&self, point: &[f64]) -> Result<(Vec<f64>, f64)> {
        let vals = self.owned_node_values()?;
        let d = self.mesh.dim;
        let coords = &self.mesh.coords[..self.mesh.n_owned_nodes * d];
        Ok(super::nearest_node_value(self.comm, d, coords, &vals, d, point))
    }

    pub fn ksp_description(&self) -> Result<String> {
        Ok(self.snes.as_ref().expect("the solid's SNES").description()?)
    }
}

/// Consistent mass matrix into `m`.
fn assemble_mass<const D: usize, const N: usize, const NF: usize>(s: &Solid, m: &mut Matrix) -> Result<()> {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let field = &s.layout.fields[0];
    let nd = N * D;
    let mut x = vec![0.0; N * D];
    let mut dofs = vec![0 as Int; nd];
    for c in 0..mesh.n_cells() {
        let rho = s.density[mesh.cell_region[c] as usize];
        mesh.cell_coords_into(c, &mut x);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                dofs[a * D + i] = field.node_dof[n] + i as Int;
            }
        }
        m.add_values(&dofs, &dofs, &consistent_mass(&e, &x, rho))?;
    }
    Ok(())
}

fn strain_energy<const D: usize, const N: usize, const NF: usize>(s: &Solid, local: &[f64]) -> f64 {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let field = &s.layout.fields[0];
    let mut x = vec![0.0; N * D];
    let mut ue = vec![0.0; N * D];
    let mut total = 0.0;
    for c in 0..mesh.n_cells() {
        mesh.cell_coords_into(c, &mut x);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                ue[a * D + i] = local[field.node_local[n] as usize + i];
            }
        }
        total += cell_energy(&e, &x, &ue, &s.laws[mesh.cell_region[c] as usize]);
    }
    total
}

/// Residual (local vector) and, with `jacobian`, the tangent into the matrix.
fn assemble<const D: usize, const N: usize, const NF: usize>(
    s: &mut Solid,
    local: &[f64],
    factor: f64,
    jacobian: bool,
) -> Result<(Vec<f64>, f64)> {
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let field = s.layout.fields[0].clone();
    let nd = N * D;
    let mut r = vec![0.0; s.layout.n_local()];
    let mut x = vec![0.0; N * D];
    let mut ue = vec![0.0; nd];
    let mut re = vec![0.0; nd];
    let mut ke = vec![0.0; nd * nd];
    let mut pos = vec![0 as Int; N];
    let mut dofs = vec![0 as Int; nd];
    let mut min_j = f64::INFINITY;
    let mut terms2 = 0.0;
    for c in 0..mesh.n_cells() {
        let reg = mesh.cell_region[c] as usize;
        mesh.cell_coords_into(c, &mut x);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            // Local position of the node's first component.
            pos[a] = field.node_local[n];
            for i in 0..D {
                ue[a * D + i] = local[pos[a] as usize + i];
                dofs[a * D + i] = field.node_dof[n] + i as Int;
            }
        }
        let mut rho_b = [0.0; D];
        for i in 0..D {
            rho_b[i] = factor * s.density[reg] * s.gravity[i];
        }
        let mj = kernels::cell(
            &e,
            &x,
            &ue,
            &s.laws[reg],
            &rho_b,
            &mut re,
            jacobian.then_some(&mut ke[..]),
        );
        min_j = min_j.min(mj);
        terms2 += re.iter().map(|v| v * v).sum::<f64>();
        for a in 0..N {
            for i in 0..D {
                r[pos[a] as usize + i] += re[a * D + i];
            }
        }
        if jacobian {
            s.jac.add_values(&dofs, &dofs, &ke)?;
        }
    }
    // Tractions: −∫ t̄ N_a on Neumann faces (dead load, reference configuration).
    let mut xf = vec![0.0; NF * D];
    let mut lf = vec![0.0; NF];
    for f in 0..mesh.n_faces() {
        for b in s.bcs.iter().filter(|b| !b.dirichlet) {
            if !b.tags.contains(&mesh.face_tag[f]) {
                continue;
            }
            for (a, &n) in mesh.face(f).iter().enumerate() {
                xf[a * D..(a + 1) * D].copy_from_slice(mesh.node(n));
            }
            for i in 0..D {
                crate::physics::transport::kernels::face_terms(
                    &face,
                    &xf,
                    0.0,
                    |p| factor * b.values[i].eval(&p[..D], 0.0),
                    None,
                    &mut lf,
                );
                for (a, &n) in mesh.face(f).iter().enumerate() {
                    r[field.node_local[n] as usize + i] -= lf[a];
                }
            }
        }
    }
    s.element_terms2 = terms2;
    Ok((r, min_j))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The element tangent is the derivative of the element residual.
    fn fd_check<const D: usize, const N: usize>() {
        let e = Q1::<D, N>::new(2);
        // A distorted element and a finite displacement.
        let corners = [
            [0., 0., 0.],
            [1., 0., 0.],
            [1., 1., 0.],
            [0., 1., 0.],
            [0., 0., 1.],
            [1., 0., 1.],
            [1., 1., 1.],
            [0., 1., 1.],
        ];
        let mut x = vec![0.0; N * D];
        let mut u = vec![0.0; N * D];
        for a in 0..N {
            for i in 0..D {
                x[a * D + i] = corners[a][i];
            }
        }
        for a in 0..N {
            for i in 0..D {
                x[a * D + i] += 0.07 * ((a * 3 + i * 5) % 7) as f64 / 7.0;
                u[a * D + i] = 0.05 * (((a * 7 + i * 3) % 5) as f64 - 2.0);
            }
        }
        let (lambda, mu) = crate::physics::materials::lame(1.4e6, 0.4);
        for law in [Law::StVenantKirchhoff { lambda, mu }, Law::NeoHooke { lambda, mu }] {
            let nd = N * D;
            let mut r0 = vec![0.0; nd];
            let mut k = vec![0.0; nd * nd];
            let rho_b = [3.0; D];
            kernels::cell(&e, &x, &u, &law, &rho_b, &mut r0, Some(&mut k));
            let scale = k.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let h = 1e-7;
            for b in 0..nd {
                let (mut up, mut um) = (u.clone(), u.clone());
                up[b] += h;
                um[b] -= h;
                let (mut rp, mut rm) = (vec![0.0; nd], vec![0.0; nd]);
                kernels::cell(&e, &x, &up, &law, &rho_b, &mut rp, None);
                kernels::cell(&e, &x, &um, &law, &rho_b, &mut rm, None);
                for a in 0..nd {
                    let fd = (rp[a] - rm[a]) / (2.0 * h);
                    let rel = (fd - k[a * nd + b]).abs() / scale;
                    assert!(
                        rel < 1e-6,
                        "{law:?} D={D} K[{a}][{b}] {} vs {fd} ({rel:e})",
                        k[a * nd + b]
                    );
                }
            }
        }
    }

    #[test]
    fn element_tangent_matches_finite_differences_2d() {
        fd_check::<2, 4>();
    }

    #[test]
    fn element_tangent_matches_finite_differences_3d() {
        fd_check::<3, 8>();
    }
}
