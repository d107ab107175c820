//! Pressure convection–diffusion (PCD) preconditioner for the Schur
//! complement of the fluid block (Kay, Loghin & Wathen 2002; Elman,
//! Silvester & Wathen, *Finite Elements and Fast Iterative Solvers*, ch. 9;
//! boundary conditions after Elman & Tuminaro 2009).
//!
//! The Jacobian's blocks are [F  −Bᵀ; B  C] with the PSPG block
//! C = (τ_M ∇q, ∇p), so the Schur complement is S = C + B F⁻¹ Bᵀ. PCD
//! rests on the commutator B M_u⁻¹ F ≈ F_p M_p⁻¹ B, i.e.
//! B F⁻¹ Bᵀ ≈ M_p F_p⁻¹ A_p, with, on the pressure space,
//!
//! ```text
//!   A_p = (∇q, ∇p),   M_p = (q, p),
//!   F_p = ρ/Δt M_p + θ [μ A_p + ρ (q, c·∇p) + ρ² (τ_M c·∇q, c·∇p)],   c = u − u_G,
//! ```
//!
//! F_p discretised like F (Galerkin plus the SUPG term) at the current
//! Newton iterate. Writing C ≈ τ_M A_p and commuting,
//! S ≈ M_p F_p⁻¹ (M_p + τ_M F_p) M_p⁻¹ A_p, hence
//!
//! ```text
//!   S⁻¹ ≈ A_p⁻¹ F_p (M_p + τ_M F_p)⁻¹
//! ```
//!
//! (τ_M inside the integrals of the second operator), with one BoomerAMG
//! V-cycle for each inverse (options `-fluid_pcd_laplace_` and
//! `-fluid_pcd_mass_`). On DFG 2D-1 this keeps the outer GMRES iterations
//! flat under refinement (docs/performance.md); the SIMPLE-type
//! A11 − A10 diag(A00)⁻¹ A01 and an effective-viscosity mass matrix both
//! grow with 1/h because neither carries convection. Measured and left out:
//! the grad–div term's γ M_p⁻¹ (more iterations, not fewer), and the other
//! operator order M_p⁻¹ F_p A_p⁻¹ (more iterations).
//!
//! Boundary conditions: A_p and F_p are held at zero on the pressure nodes
//! of do-nothing / traction (`neumann`) boundaries, where the outflow
//! condition fixes the pressure; F_p gets the Robin term −ρθ ∫ (c·n) q p on
//! inflow faces (c·n < 0) of velocity Dirichlet boundaries, without which
//! the iterations double. Enclosed flows (no `neumann` boundary) pin one
//! pressure node instead.

use crate::error::Result;
use crate::fem::sparsity::Preallocation;
use crate::fem::{DofLayout, FaceQ1, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{GhostedVector, Int, Ksp, Matrix, PetscError, ShellPreconditioner, Vector};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Field `field` of `layout` numbered on its own, as the rows of its split
/// (e.g. the pressure split of a Schur PCFIELDSPLIT: rank by rank, in the
/// layout's order).
pub fn split_layout(mesh: &LocalMesh, layout: &DofLayout, field: usize, comm: &SimpleCommunicator) -> DofLayout {
    let p = &layout.fields[field];
    let size = comm.size() as usize;
    let mut starts = vec![0u64; size];
    let mut lens = vec![0u64; size];
    comm.all_gather_into(&(p.owned_start as u64), &mut starts[..]);
    comm.all_gather_into(&(p.owned_len as u64), &mut lens[..]);
    let field_starts: Vec<usize> = starts.iter().map(|&v| v as usize).collect();
    let mut block_starts = vec![0usize; size];
    for r in 1..size {
        block_starts[r] = block_starts[r - 1] + lens[r - 1] as usize;
    }
    layout.single_field(field, mesh, &field_starts, &block_starts)
}

/// Where PCD lives: the mesh, the pressure numbered as the rows of the
/// Schur split, and the boundaries that matter.
pub struct PcdSetup<'a> {
    pub mesh: &'a LocalMesh,
    pub comm: &'a SimpleCommunicator,
    /// The pressure field alone, numbered as the Schur split's rows.
    pub pressure: &'a DofLayout,
    /// Its nonzero pattern (one scalar field).
    pub pattern: &'a Preallocation,
    /// Outflow (do-nothing or traction) boundaries: A_p, F_p held there.
    pub outflow_tags: Vec<u32>,
    /// Velocity Dirichlet boundaries: the Robin term where c·n < 0.
    pub inflow_tags: Vec<u32>,
    /// Options prefix of the two inner solves, e.g. `fluid_pcd_`.
    pub prefix: &'a str,
}

/// The flow the operators are built for (one Newton iterate).
pub struct PcdState<'a> {
    /// Per region: density and viscosity.
    pub density: &'a [f64],
    pub viscosity: &'a [f64],
    /// Local node positions of the configuration the fluid is assembled on (n × D).
    pub positions: &'a [f64],
    /// Local node values of c = u − u_G (n × D).
    pub wind: &'a [f64],
    /// None: steady.
    pub dt: Option<f64>,
    pub theta: f64,
    /// The mesh changed since the last update (A_p is rebuilt).
    pub moved: bool,
}

impl PcdState<'_> {
    /// The weight θ of the new level (1 when steady).
    fn weight(&self) -> f64 {
        if self.dt.is_some() {
            self.theta
        } else {
            1.0
        }
    }
}

/// The PCD operators, rebuilt every Newton step (the wind changes), A_p
/// only when the mesh moves.
pub struct Pcd {
    laplace: Matrix,
    convection_diffusion: Matrix,
    /// M_p + τ_M F_p.
    stabilised_mass: Matrix,
    laplace_solver: Ksp,
    mass_solver: Ksp,
    work: Vector,
    work_f: Vector,
    /// Per local node: its pressure is held at zero in A_p and F_p.
    held: Vec<bool>,
    inflow_tags: Vec<u32>,
    /// Per local node: its pressure-split row, or −1.
    node_dof: Vec<Int>,
    region_mask: u64,
    laplace_ready: bool,
}

impl Pcd {
    pub fn new(setup: &PcdSetup) -> Result<Pcd> {
        let comm = setup.comm;
        let np = setup.pressure.n_owned;
        let pattern = setup.pattern;
        let matrix = || Matrix::aij(comm, np, np, &pattern.diag, &pattern.offdiag);
        let mut laplace_solver = Ksp::new(comm, &format!("{}laplace_", setup.prefix))?;
        laplace_solver.set_from_options()?;
        let mut mass_solver = Ksp::new(comm, &format!("{}mass_", setup.prefix))?;
        mass_solver.set_from_options()?;
        let field = &setup.pressure.fields[0];
        Ok(Pcd {
            laplace: matrix()?,
            convection_diffusion: matrix()?,
            stabilised_mass: matrix()?,
            laplace_solver,
            mass_solver,
            work: Vector::new(comm, np)?,
            work_f: Vector::new(comm, np)?,
            held: held_nodes(setup)?,
            inflow_tags: setup.inflow_tags.clone(),
            node_dof: field.node_dof.clone(),
            region_mask: field.region_mask,
            laplace_ready: false,
        })
    }

    /// Assemble the operators for the flow `state`.
    pub fn update(&mut self, mesh: &LocalMesh, state: &PcdState) -> Result<()> {
        let with_laplace = !self.laplace_ready || state.moved;
        if with_laplace {
            self.laplace.zero_entries()?;
        }
        self.convection_diffusion.zero_entries()?;
        self.stabilised_mass.zero_entries()?;
        // Assemble (collectively) even after a local error, then report it.
        let assembled = if mesh.dim == 2 {
            self.assemble::<2, 4, 2>(mesh, state, with_laplace)
        } else {
            self.assemble::<3, 8, 4>(mesh, state, with_laplace)
        };
        if with_laplace {
            self.laplace.assemble()?;
        }
        self.convection_diffusion.assemble()?;
        self.stabilised_mass.assemble()?;
        assembled?;
        self.mass_solver
            .set_operators(&self.stabilised_mass, &self.stabilised_mass)?;
        if with_laplace {
            self.laplace_solver.set_operators(&self.laplace, &self.laplace)?;
            self.laplace_ready = true;
        }
        Ok(())
    }

    fn in_fluid(&self, region: u32) -> bool {
        self.region_mask & (1u64 << region) != 0
    }

    fn assemble<const D: usize, const N: usize, const NF: usize>(
        &mut self,
        mesh: &LocalMesh,
        state: &PcdState,
        with_laplace: bool,
    ) -> Result<()> {
        let e = Q1::<D, N>::new(2);
        let (theta, inv_dt) = (state.weight(), state.dt.map_or(0.0, |dt| 1.0 / dt));
        let mut x = [0.0; 24];
        let mut wind = [[0.0; D]; N];
        let mut dofs = [0 as Int; N];
        let mut g = [[0.0; D]; N];
        let (mut ke, mut fe, mut se) = ([0.0; 64], [0.0; 64], [0.0; 64]);
        for c in 0..mesh.n_cells() {
            let reg = mesh.cell_region[c];
            if !self.in_fluid(reg) {
                continue;
            }
            let (rho, mu) = (state.density[reg as usize], state.viscosity[reg as usize]);
            let nodes = mesh.cell(c);
            for (a, &n) in nodes.iter().enumerate() {
                dofs[a] = self.node_dof[n];
                x[a * D..(a + 1) * D].copy_from_slice(&state.positions[n * D..(n + 1) * D]);
                for i in 0..D {
                    wind[a][i] = state.wind[n * D + i];
                }
            }
            let x = &x[..N * D];
            let volume: f64 = (0..e.rule.len())
                .map(|q| e.gradients(q, x, &mut g) * e.rule.weights[q])
                .sum();
            let h = volume.abs().powf(1.0 / D as f64);
            ke[..N * N].fill(0.0);
            fe[..N * N].fill(0.0);
            se[..N * N].fill(0.0);
            for q in 0..e.rule.len() {
                let w = e.gradients(q, x, &mut g) * e.rule.weights[q];
                let nq = &e.values[q];
                let mut cq = [0.0; D];
                for a in 0..N {
                    for i in 0..D {
                        cq[i] += nq[a] * wind[a][i];
                    }
                }
                let speed = cq.iter().map(|v| v * v).sum::<f64>().sqrt();
                // τ_M exactly as in the element residual (kernels.rs).
                let tau_m = 1.0 / ((2.0 * rho * speed / h).powi(2) + (12.0 * mu / (h * h)).powi(2)).sqrt();
                let mut c_grad = [0.0; N];
                for a in 0..N {
                    c_grad[a] = (0..D).map(|i| cq[i] * g[a][i]).sum();
                }
                for a in 0..N {
                    for b in 0..N {
                        let grad_dot: f64 = (0..D).map(|i| g[a][i] * g[b][i]).sum();
                        let mass = nq[a] * nq[b];
                        let supg = tau_m * rho * c_grad[a] * (rho * inv_dt * nq[b] + theta * rho * c_grad[b]);
                        let f = rho * inv_dt * mass + theta * (mu * grad_dot + rho * nq[a] * c_grad[b]) + supg;
                        ke[a * N + b] += w * grad_dot;
                        fe[a * N + b] += w * f;
                        se[a * N + b] += w * (mass + tau_m * f);
                    }
                }
            }
            self.hold(nodes, &mut ke[..N * N]);
            self.hold(nodes, &mut fe[..N * N]);
            if with_laplace {
                self.laplace.add_values(&dofs, &dofs, &ke[..N * N])?;
            }
            self.convection_diffusion.add_values(&dofs, &dofs, &fe[..N * N])?;
            self.stabilised_mass.add_values(&dofs, &dofs, &se[..N * N])?;
        }
        self.inflow_terms::<D, NF>(mesh, state)
    }

    /// Decouple the held nodes of an element matrix, keeping their diagonal.
    fn hold(&self, nodes: &[usize], m: &mut [f64]) {
        let n = nodes.len();
        for a in 0..n {
            for b in 0..n {
                if a != b && (self.held[nodes[a]] || self.held[nodes[b]]) {
                    m[a * n + b] = 0.0;
                }
            }
        }
    }

    /// The Robin condition μ∂p/∂n − ρ(c·n)p = 0 on inflow faces of velocity
    /// Dirichlet boundaries: −θρ ∫ (c·n) q p where c·n < 0 (Elman & Tuminaro 2009).
    fn inflow_terms<const D: usize, const NF: usize>(&mut self, mesh: &LocalMesh, state: &PcdState) -> Result<()> {
        let theta = state.weight();
        let face = FaceQ1::<D, NF>::new(2);
        let x = state.positions;
        let mut xf = [0.0; 12];
        let mut dofs = [0 as Int; NF];
        let mut fe = [0.0; 16];
        for f in 0..mesh.n_faces() {
            if !self.inflow_tags.contains(&mesh.face_tag[f]) {
                continue;
            }
            let c = mesh.face_cell[f];
            let reg = mesh.cell_region[c];
            if !self.in_fluid(reg) {
                continue;
            }
            let rho = state.density[reg as usize];
            let nodes = mesh.face(f);
            let mut centre = [0.0; 3];
            for (a, &n) in nodes.iter().enumerate() {
                dofs[a] = self.node_dof[n];
                xf[a * D..(a + 1) * D].copy_from_slice(&x[n * D..(n + 1) * D]);
                for i in 0..D {
                    centre[i] += x[n * D + i] / NF as f64;
                }
            }
            let cell_nodes = mesh.cell(c);
            let mut cell_centre = [0.0; 3];
            for &n in cell_nodes {
                for i in 0..D {
                    cell_centre[i] += x[n * D + i] / cell_nodes.len() as f64;
                }
            }
            fe[..NF * NF].fill(0.0);
            for q in 0..face.rule.len() {
                let (m, mut nrm) = face.measure_and_normal(q, &xf[..NF * D]);
                let outward: f64 = (0..D).map(|i| nrm[i] * (centre[i] - cell_centre[i])).sum();
                if outward < 0.0 {
                    nrm.iter_mut().for_each(|v| *v = -*v);
                }
                let nq = &face.values[q];
                let mut cn = 0.0;
                for (a, &n) in nodes.iter().enumerate() {
                    for i in 0..D {
                        cn += nq[a] * state.wind[n * D + i] * nrm[i];
                    }
                }
                if cn >= 0.0 {
                    continue;
                }
                let w = m * face.rule.weights[q];
                for a in 0..NF {
                    for b in 0..NF {
                        fe[a * NF + b] -= w * theta * rho * cn * nq[a] * nq[b];
                    }
                }
            }
            self.hold(nodes, &mut fe[..NF * NF]);
            self.convection_diffusion.add_values(&dofs, &dofs, &fe[..NF * NF])?;
        }
        Ok(())
    }
}

impl ShellPreconditioner for Pcd {
    /// y = A_p⁻¹ F_p (M_p + τ_M F_p)⁻¹ x.
    fn apply(&mut self, x: &Vector, y: &mut Vector) -> std::result::Result<(), PetscError> {
        self.mass_solver.solve(x, &mut self.work)?;
        self.convection_diffusion.mult(&self.work, &mut self.work_f)?;
        self.laplace_solver.solve(&self.work_f, y)?;
        Ok(())
    }
}

/// Local nodes whose pressure PCD holds at zero: those on `neumann`
/// boundaries (known to every rank that has the node), or, with none, the
/// pressure node numbered 0.
fn held_nodes(setup: &PcdSetup) -> Result<Vec<bool>> {
    let mesh = setup.mesh;
    let pressure = setup.pressure;
    let field = &pressure.fields[0];
    let mut marker = GhostedVector::new(setup.comm, pressure.n_owned, &pressure.ghosts)?;
    marker.vector_mut().set_all(0.0)?;
    let mut marked: Vec<Int> = Vec::new();
    for f in 0..mesh.n_faces() {
        if setup.outflow_tags.contains(&mesh.face_tag[f]) {
            marked.extend(mesh.face(f).iter().map(|&n| field.node_dof[n]).filter(|&d| d >= 0));
        }
    }
    let mut any = 0u64;
    setup
        .comm
        .all_reduce_into(&(marked.len() as u64), &mut any, SystemOperation::sum());
    if any == 0 {
        marked.extend((0..mesh.n_nodes()).map(|n| field.node_dof[n]).filter(|&d| d == 0));
    }
    marked.sort_unstable();
    marked.dedup();
    marker.vector_mut().add_values(&marked, &vec![1.0; marked.len()])?;
    marker.vector_mut().assemble()?;
    marker.update_ghosts()?;
    let mut values = Vec::new();
    marker.read_local_into(&mut values)?;
    Ok((0..mesh.n_nodes())
        .map(|n| field.node_local[n] >= 0 && values[field.node_local[n] as usize] > 0.0)
        .collect())
}
