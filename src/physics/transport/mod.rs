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
//! Files: [`kernels`] (region coefficients, pointwise physics, element
//! residual and Jacobian), `assembly` (loops over cells and faces), `step`
//! (the θ-scheme problem SNES solves and the step's mass balance), this
//! file (set-up, state, restart, statistics; solver options under
//! `-transport_`, defaults in [`default_options`]).

use super::Discrete;
use crate::case::{BoundaryField, BoundaryKind, KineticsKind, LoadedCase, TransportForm};
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::assembly::cell_local_into;
use crate::fem::csr::ScalarPattern;
use crate::fem::{DofLayout, FaceQ1, FieldDofs, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{Eval, GhostedVector, Int, Matrix, NonlinearProblem, Options, Snes, Vector};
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

mod assembly;
pub mod kernels;
mod step;

use assembly::*;
pub use kernels::{Form, RegionModel};
use step::*;

impl<'m> Transport<'m> {
    pub fn new(case: &LoadedCase, d: Discrete<'m>) -> Result<Self> {
        Self::build(case, d, false)
    }

    /// Transport on the kinematics of another solver: before each step,
    /// [`Transport::set_flow`] gives the node positions and velocities.
    pub fn coupled(case: &LoadedCase, d: Discrete<'m>) -> Result<Self> {
        Self::build(case, d, true)
    }

    fn build(case: &LoadedCase, d: Discrete<'m>, external: bool) -> Result<Self> {
        let Discrete { mesh, layout, comm } = d;
        let c = &case.case;
        let dim = mesh.dim;
        let regions = region_models(case, mesh)?;
        let bcs = boundary_conditions(case, mesh)?;
        let (velocity, motion) = prescribed_kinematics(case)?;
        // Reaction Jacobians are symmetric; convection (u or a moving mesh) is not.
        let symmetric =
            velocity.iter().all(|v| v.is_constant() && v.eval(&[], 0.0) == 0.0) && motion.is_none() && !external;
        Options::insert_defaults(&c.solver.options)?;
        Options::insert_defaults(&default_options(dim, symmetric))?;
        let t0 = std::time::Instant::now();
        let (pattern, jac, snes) = nonlinear_solver(case, mesh, &layout, comm)?;
        let matrix_setup = t0.elapsed().as_secs_f64();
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
        // Condition index + 1 so that 0 means free; the larger index wins at corners.
        let marker = self.on_dirichlet_nodes(|bi, _, _| (bi + 1) as f64)?;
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
        let (idx, val) = by_dim!(self.mesh.dim, face_areas(self, tag); 2; 4);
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
        let motion = self.motion.as_deref();
        super::prescribed_motion(self.mesh, motion, (t, dt), &self.x_old, &mut self.x_new, &mut self.ug);
        for n in 0..self.mesh.n_nodes() {
            let x = &self.x_new[n * d..(n + 1) * d];
            for i in 0..d {
                self.u_new[n * d + i] = self.velocity.get(i).map_or(0.0, |v| v.eval(x, t));
            }
        }
    }

    /// Dirichlet values at time `t` written into `v` (owned rows of the constrained dofs).
    fn dirichlet_values(&self, t: f64) -> Result<Vector> {
        let d = self.mesh.dim;
        self.on_dirichlet_nodes(|_, b, n| b.value.eval(&self.x_new[n * d..(n + 1) * d], t))
    }

    /// A vector with `value(condition index, condition, node)` at the
    /// nodes of every Dirichlet face of this rank (zero elsewhere; where
    /// conditions meet, the later one wins).
    fn on_dirichlet_nodes(&self, value: impl Fn(usize, &Bc, usize) -> f64) -> Result<Vector> {
        let mut v = Vector::new(self.comm, self.layout.n_owned)?;
        v.set_all(0.0)?;
        let (mut idx, mut val) = (Vec::new(), Vec::new());
        let dirichlet = self
            .bcs
            .iter()
            .enumerate()
            .filter(|(_, b)| matches!(b.kind, BcKind::Dirichlet));
        for (bi, b) in dirichlet {
            for f in (0..self.mesh.n_faces()).filter(|&f| b.tags.contains(&self.mesh.face_tag[f])) {
                for &n in self.mesh.face(f) {
                    idx.push(self.field().node_dof[n]);
                    val.push(value(bi, b, n));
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

    /// ∫Φ over each region (current configuration), all ranks.
    pub fn region_masses(&self) -> Result<Vec<(String, f64)>> {
        let local = self.local_values()?;
        let mut out = Vec::new();
        for (r, name) in self.mesh.regions.iter().enumerate() {
            let v = by_dim!(
                self.mesh.dim,
                integrate_local(self, &self.x_new, &local, Some(r as u32)); 2; 4
            );
            let mut g = 0.0f64;
            self.comm.all_reduce_into(&v, &mut g, SystemOperation::sum());
            out.push((name.clone(), g));
        }
        Ok(out)
    }

    /// Zero the owned Dirichlet rows of `v`.
    fn zero_dirichlet(&self, v: &mut Vector) -> Result<()> {
        crate::physics::zero_rows(v, &self.dirichlet_rows, self.layout.rank_start)
    }

    /// Sum a local (owned + ghost) vector into a global one.
    fn local_to_global(&self, local: &[f64]) -> Result<Vector> {
        crate::physics::local_to_global(self.comm, &self.layout, local)
    }

    pub fn local_values(&self) -> Result<Vec<f64>> {
        let mut v = Vec::new();
        self.phi.read_local_into(&mut v)?;
        Ok(v)
    }

    /// Values at every local node (owned and ghost), by local node.
    pub fn local_node_values(&self) -> Result<Vec<f64>> {
        let local = self.local_values()?;
        let f = self.field();
        Ok(f.node_local
            .iter()
            .map(|&k| if k >= 0 { local[k as usize] } else { 0.0 })
            .collect())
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
        let blocks = crate::physics::owned_blocks(self.mesh, &self.layout, &["substrate"], |_, _| 0);
        let perturb = crate::physics::jacobian_perturbation(case, &blocks.names)?;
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
        let integral = by_dim!(self.mesh.dim, integrate_local(self, &self.x_new, &local, None); 2; 4);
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
        let (l2, h1) = by_dim!(self.mesh.dim, error_integrals(self, &local, exact, &grads, t); 2; 4);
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

/// The transport model of each region, from its material.
fn region_models(case: &LoadedCase, mesh: &LocalMesh) -> Result<Vec<RegionModel>> {
    let mut regions = Vec::new();
    for name in &mesh.regions {
        let m = &case.case.materials[name];
        let form = match m.form {
            TransportForm::Conservative => Form::Conservative,
            TransportForm::Convective => Form::Convective,
        };
        regions.push(RegionModel {
            diffusivity: m.diffusivity,
            kinetics: kinetics_of(m),
            form,
            source: case.expr(&format!("materials.{name}.source"), &m.source)?,
        });
    }
    Ok(regions)
}

/// The substrate's boundary conditions (growth cases also list the flow's,
/// which are skipped).
fn boundary_conditions(case: &LoadedCase, mesh: &LocalMesh) -> Result<Vec<Bc>> {
    let mut bcs = Vec::new();
    let own = |b: &&crate::case::Boundary| b.field != Some(BoundaryField::Flow);
    for (i, b) in case.case.boundary.iter().enumerate().filter(|(_, b)| own(b)) {
        let kind = match b.kind {
            BoundaryKind::Dirichlet => BcKind::Dirichlet,
            BoundaryKind::Neumann => BcKind::Neumann,
            BoundaryKind::Robin | BoundaryKind::Slip => BcKind::Robin(b.coefficient),
        };
        let tags = crate::physics::tag_ids(mesh, &b.tags);
        bcs.push(Bc {
            tags,
            kind,
            value: case.expr(&format!("boundary[{i}].value"), &b.value)?,
        });
    }
    Ok(bcs)
}

/// The case's prescribed velocity and mesh displacement (if any).
fn prescribed_kinematics(case: &LoadedCase) -> Result<(Vec<Expr>, Option<Vec<Expr>>)> {
    let c = &case.case;
    let list = |key: &str, v: &[String]| -> Result<Vec<Expr>> {
        v.iter()
            .enumerate()
            .map(|(i, e)| Ok(case.expr(&format!("{key}[{i}]"), e)?))
            .collect()
    };
    let velocity = list("transport.velocity", &c.transport.velocity)?;
    let motion = match &c.mesh_motion {
        Some(mm) => Some(list("mesh_motion.displacement", &mm.displacement)?),
        None => None,
    };
    Ok((velocity, motion))
}

/// The Jacobian's sparsity and matrix, and the SNES under `-transport_`.
fn nonlinear_solver(
    case: &LoadedCase,
    mesh: &LocalMesh,
    layout: &DofLayout,
    comm: &SimpleCommunicator,
) -> Result<(ScalarPattern, Matrix, Snes)> {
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
    let s = &case.case.solver;
    let tolerances = crate::physics::newton_tolerances(s, 0.0);
    let mut snes = Snes::new(comm, "transport_", layout.n_owned, tolerances)?;
    snes.set_jacobian(&jac)?;
    snes.set_from_options()?;
    Ok((pattern, jac, snes))
}
