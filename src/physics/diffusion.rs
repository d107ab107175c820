//! Scalar diffusion–reaction, steady or transient with one-step-θ:
//!
//! ```text
//!   ∂u/∂t − ∇·(D ∇u) + κ u = f        in Ω   (D, κ, f per region)
//!   u = g                               on Γ_D
//!   D ∇u·n = g                          on Γ_N
//!   D ∇u·n = α (u_ref − u)              on Γ_R
//! ```
//!
//! Three layers: pointwise/element kernels ([`kernels`]), the assembly
//! loops over cells and faces (this file), and the solver configuration
//! (PETSc options under the prefix `-transport_`).

use crate::case::LoadedCase;
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::assembly::{cell_dofs_into, cell_local_into, face_coords_into};
use crate::fem::csr::ScalarPattern;
use crate::fem::{DofLayout, FaceQ1, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{GhostedVector, Int, Ksp, Matrix, Options, Vector};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Default solver: CG with BoomerAMG (HMIS coarsening, ext+i
/// interpolation, symmetric SOR smoothing). The strength threshold is the
/// usual 0.25 in 2D; 3D Q1 stencils need a higher one (0.7 measured best:
/// flat iteration counts from 16³ to 64³, docs/performance.md).
pub fn default_options(dim: usize) -> String {
    let strong = if dim == 2 { 0.25 } else { 0.7 };
    format!(
        "-transport_ksp_type cg -transport_pc_type hypre -transport_pc_hypre_type boomeramg \
-transport_ksp_rtol 1e-10 -transport_ksp_atol 1e-50 -transport_ksp_norm_type unpreconditioned \
-transport_pc_hypre_boomeramg_coarsen_type HMIS -transport_pc_hypre_boomeramg_interp_type ext+i \
-transport_pc_hypre_boomeramg_P_max 4 -transport_pc_hypre_boomeramg_agg_nl 0 \
-transport_pc_hypre_boomeramg_relax_type_all symmetric-SOR/Jacobi \
-transport_pc_hypre_boomeramg_strong_threshold {strong}"
    )
}

pub mod kernels {
    //! Element kernels: no PETSc, no mesh, only numbers.
    use crate::fem::{FaceQ1, Q1};

    /// Stiffness `D ∇N_a·∇N_b + κ N_a N_b` and mass `N_a N_b`, both
    /// `N × N` row-major, for a cell with node coordinates `x`.
    /// Returns the smallest Jacobian determinant (≤ 0: inverted cell).
    #[inline]
    pub fn cell_matrices<const D: usize, const N: usize>(
        e: &Q1<D, N>,
        x: &[f64],
        diffusivity: f64,
        kappa: f64,
        stiffness: &mut [f64],
        mass: Option<&mut [f64]>,
    ) -> f64 {
        stiffness[..N * N].fill(0.0);
        let mut mass = mass;
        if let Some(m) = mass.as_deref_mut() {
            m[..N * N].fill(0.0);
        }
        let mut g = [[0.0; D]; N];
        let mut min_det = f64::INFINITY;
        for q in 0..e.rule.len() {
            let det = e.gradients(q, x, &mut g);
            min_det = min_det.min(det);
            let w = det * e.rule.weights[q];
            let wd = w * diffusivity;
            let wk = w * kappa;
            let nv = &e.values[q];
            for a in 0..N {
                let ga = g[a];
                let row = &mut stiffness[a * N..(a + 1) * N];
                for b in a..N {
                    let mut dot = 0.0;
                    for i in 0..D {
                        dot += ga[i] * g[b][i];
                    }
                    row[b] += wd * dot;
                }
            }
            if kappa != 0.0 {
                for a in 0..N {
                    for b in a..N {
                        stiffness[a * N + b] += wk * nv[a] * nv[b];
                    }
                }
            }
            if let Some(m) = mass.as_deref_mut() {
                for a in 0..N {
                    for b in a..N {
                        m[a * N + b] += w * nv[a] * nv[b];
                    }
                }
            }
        }
        for a in 0..N {
            for b in 0..a {
                stiffness[a * N + b] = stiffness[b * N + a];
            }
        }
        if let Some(m) = mass {
            for a in 0..N {
                for b in 0..a {
                    m[a * N + b] = m[b * N + a];
                }
            }
        }
        min_det
    }

    /// `∫ f N_a` over a cell, `f` evaluated at the quadrature points.
    #[inline]
    pub fn cell_load<const D: usize, const N: usize>(
        e: &Q1<D, N>,
        x: &[f64],
        f: impl Fn(&[f64; 3]) -> f64,
        load: &mut [f64],
    ) {
        load[..N].fill(0.0);
        let mut g = [[0.0; D]; N];
        for q in 0..e.rule.len() {
            let det = e.gradients(q, x, &mut g);
            let p = e.position(q, x);
            let w = det * e.rule.weights[q] * f(&p);
            for a in 0..N {
                load[a] += w * e.values[q][a];
            }
        }
    }

    /// Face terms: `∫ α N_a N_b` into `matrix` (if given) and `∫ h N_a` into `load`.
    #[inline]
    pub fn face_terms<const D: usize, const NF: usize>(
        e: &FaceQ1<D, NF>,
        x: &[f64],
        alpha: f64,
        h: impl Fn(&[f64; 3]) -> f64,
        matrix: Option<&mut [f64]>,
        load: &mut [f64],
    ) {
        load[..NF].fill(0.0);
        let mut matrix = matrix;
        if let Some(m) = matrix.as_deref_mut() {
            m[..NF * NF].fill(0.0);
        }
        for q in 0..e.rule.len() {
            let (ds, _) = e.measure_and_normal(q, x);
            let w = ds * e.rule.weights[q];
            let p = e.position(q, x);
            let hv = h(&p);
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

/// Material data per region id.
struct Coefficients {
    diffusivity: Vec<f64>,
    kappa: Vec<f64>,
    source: Vec<Expr>,
}

/// Per-step numbers that go to the time series and summary.
#[derive(Debug, Clone, Default)]
pub struct StepStats {
    pub iterations: usize,
    pub residual_norm: f64,
}

/// Wall seconds per phase (this rank).
#[derive(Debug, Clone, Copy, Default)]
pub struct Timings {
    /// Creating the matrices with their sparsity pattern (once).
    pub matrix_setup: f64,
    /// Element loop, MatSetValues and MatAssembly of K (and M).
    pub matrix_assembly: f64,
    /// Load vectors and the right-hand side.
    pub load_assembly: f64,
    /// System matrix, boundary conditions, KSPSetUp (AMG hierarchy).
    pub pc_setup: f64,
    /// KSPSolve.
    pub solve: f64,
}

/// Integral errors against an exact solution.
#[derive(Debug, Clone, Copy)]
pub struct Errors {
    pub l2: f64,
    pub h1: f64,
}

pub struct Diffusion<'m> {
    mesh: &'m LocalMesh,
    comm: &'m SimpleCommunicator,
    pub layout: DofLayout,
    coeffs: Coefficients,
    bcs: Vec<Bc>,
    theta: f64,
    dt: Option<f64>,
    /// K (stiffness + reaction + Robin) and M (mass, transient only).
    pattern: ScalarPattern,
    k: Matrix,
    m: Option<Matrix>,
    /// The system matrix as assembled and with Dirichlet rows/columns replaced.
    a_full: Option<Matrix>,
    a_bc: Option<Matrix>,
    ksp: Ksp,
    pub u: GhostedVector,
    dirichlet_rows: Vec<Int>,
    /// F(t) of the last step (transient), reused as the old load.
    load_prev: Option<Vector>,
    pub timings: Timings,
    pub min_jacobian: f64,
}

/// Dispatch on dimension once.
macro_rules! by_dim {
    ($dim:expr, $f:ident ( $($arg:expr),* )) => {
        if $dim == 2 { $f::<2, 4, 2>($($arg),*) } else { $f::<3, 8, 4>($($arg),*) }
    };
}

impl<'m> Diffusion<'m> {
    pub fn new(
        case: &LoadedCase,
        mesh: &'m LocalMesh,
        layout: DofLayout,
        comm: &'m SimpleCommunicator,
    ) -> Result<Self> {
        let c = &case.case;
        let nreg = mesh.regions.len();
        let mut coeffs = Coefficients {
            diffusivity: vec![0.0; nreg],
            kappa: vec![0.0; nreg],
            source: vec![Expr::constant(0.0); nreg],
        };
        for (r, name) in mesh.regions.iter().enumerate() {
            let m = &c.materials[name];
            coeffs.diffusivity[r] = m.diffusivity;
            coeffs.kappa[r] = m.reaction_rate;
            coeffs.source[r] = case.expr(&format!("materials.{name}.source"), &m.source)?;
        }
        let mut bcs = Vec::new();
        for (i, b) in c.boundary.iter().enumerate() {
            let kind = match b.kind.as_str() {
                "dirichlet" => BcKind::Dirichlet,
                "neumann" => BcKind::Neumann,
                _ => BcKind::Robin(b.coefficient),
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
        let dt = if c.time.steady { None } else { Some(c.time.dt) };

        Options::insert_defaults(&c.solver.options)?;
        Options::insert_defaults(&default_options(mesh.dim))?;

        let pattern = ScalarPattern::build(mesh, &layout.fields[0]).map_err(Error::input)?;
        let n = layout.n_owned;
        // Matrices with their final pattern; values come at assembly.
        let t0 = std::time::Instant::now();
        let zeros = vec![0.0; pattern.n_values()];
        let (rows, starts, cols) = (&pattern.row_dof, &pattern.row_start, &pattern.cols);
        let k = Matrix::from_local_csr(comm, n, rows, starts, cols, &zeros)?;
        let m = if dt.is_some() {
            Some(Matrix::from_local_csr(comm, n, rows, starts, cols, &zeros)?)
        } else {
            None
        };
        let matrix_setup = t0.elapsed().as_secs_f64();
        let ksp = Ksp::new(comm, "transport_")?;
        let u = GhostedVector::new(comm, n, &layout.ghosts)?;
        let mut s = Diffusion {
            mesh,
            comm,
            layout,
            coeffs,
            bcs,
            theta: c.time.theta,
            dt,
            pattern,
            k,
            m,
            a_full: None,
            a_bc: None,
            ksp,
            u,
            dirichlet_rows: Vec::new(),
            load_prev: None,
            timings: Timings {
                matrix_setup,
                ..Timings::default()
            },
            min_jacobian: f64::INFINITY,
        };
        s.dirichlet_rows = s.find_dirichlet_rows()?;
        Ok(s)
    }

    fn field(&self) -> &crate::fem::FieldDofs {
        &self.layout.fields[0]
    }

    /// Owned rows constrained by a Dirichlet condition on any rank's faces.
    fn find_dirichlet_rows(&self) -> Result<Vec<Int>> {
        let mut marker = Vector::new(self.comm, self.layout.n_owned)?;
        marker.set_all(0.0)?;
        let dofs = self.dirichlet_face_dofs();
        let ones = vec![1.0; dofs.len()];
        marker.set_values(&dofs, &ones)?;
        marker.assemble()?;
        let start = self.layout.rank_start as Int;
        Ok(marker.read(|v| {
            v.iter()
                .enumerate()
                .filter(|(_, &x)| x != 0.0)
                .map(|(i, _)| start + i as Int)
                .collect()
        })?)
    }

    /// Global dofs on this rank's Dirichlet faces (may include other ranks' dofs).
    fn dirichlet_face_dofs(&self) -> Vec<Int> {
        let mut out = Vec::new();
        for f in 0..self.mesh.n_faces() {
            if self
                .bcs
                .iter()
                .any(|b| matches!(b.kind, BcKind::Dirichlet) && b.tags.contains(&self.mesh.face_tag[f]))
            {
                for &n in self.mesh.face(f) {
                    out.push(self.field().node_dof[n]);
                }
            }
        }
        out
    }

    /// Dirichlet values at time `t` on the constrained dofs of `x`
    /// (other entries untouched unless `zero_rest`).
    fn dirichlet_values(&self, t: f64, x: &mut Vector, zero_rest: bool) -> Result<()> {
        if zero_rest {
            x.set_all(0.0)?;
        }
        let mut idx = Vec::new();
        let mut val = Vec::new();
        for f in 0..self.mesh.n_faces() {
            for b in &self.bcs {
                if matches!(b.kind, BcKind::Dirichlet) && b.tags.contains(&self.mesh.face_tag[f]) {
                    for &n in self.mesh.face(f) {
                        idx.push(self.field().node_dof[n]);
                        val.push(b.value.eval(self.mesh.node(n), t));
                    }
                }
            }
        }
        x.set_values(&idx, &val)?;
        x.assemble()?;
        Ok(())
    }

    /// Assemble K (and M) and the system matrix; set up the KSP.
    pub fn assemble_operators(&mut self) -> Result<()> {
        let t0 = std::time::Instant::now();
        let (kv, mv, local_min) = by_dim!(self.mesh.dim, assemble_matrices(self));
        let p = &self.pattern;
        self.k.update_from_local_csr(&p.row_dof, &p.row_start, &p.cols, &kv)?;
        if let (Some(m), Some(mv)) = (self.m.as_mut(), mv) {
            m.update_from_local_csr(&p.row_dof, &p.row_start, &p.cols, &mv)?;
        }
        self.timings.matrix_assembly += t0.elapsed().as_secs_f64();
        let mut min_det = 0.0f64;
        self.comm
            .all_reduce_into(&local_min, &mut min_det, SystemOperation::min());
        self.min_jacobian = min_det;
        if min_det <= 0.0 {
            return Err(Error::input(format!(
                "the mesh has an inverted cell (Jacobian {min_det:.3e}); check the mesh file or grading"
            )));
        }
        let t0 = std::time::Instant::now();
        // a_full = K (steady) or M/dt + θK (transient), same pattern.
        let a_full = build_system(&self.k, self.m.as_ref(), self.dt, self.theta)?;
        let mut a_bc = a_full.duplicate(true)?;
        let (x, mut b) = (
            Vector::new(self.comm, self.layout.n_owned)?,
            Vector::new(self.comm, self.layout.n_owned)?,
        );
        a_bc.zero_rows_columns(&self.dirichlet_rows, 1.0, &x, &mut b)?;
        a_bc.set_symmetric(true)?;
        self.ksp.set_operators(&a_bc, &a_bc)?;
        self.a_full = Some(a_full);
        self.a_bc = Some(a_bc);
        self.ksp.set_from_options()?;
        self.ksp.set_up()?;
        self.timings.pc_setup += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Load vector F(t): sources, Neumann data, Robin reference values.
    pub fn load(&self, t: f64) -> Result<Vector> {
        let mut f = Vector::new(self.comm, self.layout.n_owned)?;
        f.set_all(0.0)?;
        by_dim!(self.mesh.dim, assemble_load(self, t, &mut f))?;
        f.assemble()?;
        Ok(f)
    }

    /// Set `u` to the initial condition (Dirichlet values at t = 0 imposed).
    pub fn set_initial(&mut self, init: &Expr) -> Result<()> {
        let field = self.field().clone();
        let mesh = self.mesh;
        let start = self.layout.rank_start;
        self.u.vector_mut().write(|v| {
            for n in 0..mesh.n_owned_nodes {
                if field.node_dof[n] >= 0 {
                    v[field.node_dof[n] as usize - start] = init.eval(mesh.node(n), 0.0);
                }
            }
        })?;
        let mut tmp = self.u.vector().duplicate()?;
        tmp.copy_from(self.u.vector())?;
        self.dirichlet_values(0.0, &mut tmp, false)?;
        self.u.vector_mut().copy_from(&tmp)?;
        self.u.update_ghosts()?;
        Ok(())
    }

    /// Solve the steady problem (at time `t`), or advance one step from `t`
    /// to `t + dt`.
    pub fn solve(&mut self, t: f64) -> Result<StepStats> {
        let t0 = std::time::Instant::now();
        let (t_new, mut b) = match self.dt {
            None => (t, self.load(t)?),
            Some(dt) => {
                let f_old = match self.load_prev.take() {
                    Some(f) => f,
                    None => self.load(t)?,
                };
                let f_new = self.load(t + dt)?;
                let mut b = Vector::new(self.comm, self.layout.n_owned)?;
                let mut tmp = Vector::new(self.comm, self.layout.n_owned)?;
                self.m
                    .as_ref()
                    .expect("transient runs have a mass matrix")
                    .mult(self.u.vector(), &mut b)?;
                b.scale(1.0 / dt)?;
                self.k.mult(self.u.vector(), &mut tmp)?;
                b.axpy(-(1.0 - self.theta), &tmp)?;
                b.axpy(self.theta, &f_new)?;
                b.axpy(1.0 - self.theta, &f_old)?;
                self.load_prev = Some(f_new);
                (t + dt, b)
            }
        };
        self.timings.load_assembly += t0.elapsed().as_secs_f64();
        // Lift the Dirichlet values: b -= A x_D, then b = x_D on constrained rows.
        let mut xd = Vector::new(self.comm, self.layout.n_owned)?;
        self.dirichlet_values(t_new, &mut xd, true)?;
        let mut axd = Vector::new(self.comm, self.layout.n_owned)?;
        self.a_full
            .as_ref()
            .expect("operators assembled before solving")
            .mult(&xd, &mut axd)?;
        b.axpy(-1.0, &axd)?;
        let start = self.layout.rank_start;
        let rows: Vec<usize> = self.dirichlet_rows.iter().map(|&r| r as usize - start).collect();
        let vals: Vec<f64> = xd.read(|v| rows.iter().map(|&i| v[i]).collect())?;
        b.write(|bv| {
            for (&i, &v) in rows.iter().zip(&vals) {
                bv[i] = v;
            }
        })?;
        self.ksp.set_initial_guess_nonzero(true)?;
        let t0 = std::time::Instant::now();
        let stats = self.ksp.solve(&b, self.u.vector_mut())?;
        self.timings.solve += t0.elapsed().as_secs_f64();
        self.u.update_ghosts()?;
        Ok(StepStats {
            iterations: stats.iterations,
            residual_norm: stats.residual_norm,
        })
    }

    /// Local values (owned then ghost) of the current solution.
    pub fn local_values(&self) -> Result<Vec<f64>> {
        let mut v = Vec::new();
        self.u.read_local_into(&mut v)?;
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

    /// Global min, max and integral of u.
    pub fn statistics(&self) -> Result<(f64, f64, f64)> {
        let vals = self.owned_node_values()?;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &v in &vals {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        let local = self.local_values()?;
        let integral_local = by_dim!(self.mesh.dim, integrate(self, &local));
        let (mut glo, mut ghi, mut gint) = (0.0f64, 0.0f64, 0.0f64);
        self.comm.all_reduce_into(&lo, &mut glo, SystemOperation::min());
        self.comm.all_reduce_into(&hi, &mut ghi, SystemOperation::max());
        self.comm
            .all_reduce_into(&integral_local, &mut gint, SystemOperation::sum());
        Ok((glo, ghi, gint))
    }

    /// L2 and H1-seminorm errors against `exact` at time `t`.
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
        Ok(format!("{} + {}", self.ksp.ksp_type()?, self.ksp.pc_type()?))
    }
}

/// K (steady) or M/dt + θK (transient).
fn build_system(k: &Matrix, m: Option<&Matrix>, dt: Option<f64>, theta: f64) -> Result<Matrix> {
    let mut a = k.duplicate(true)?;
    if let (Some(m), Some(dt)) = (m, dt) {
        a.scale(theta)?;
        a.axpy(1.0 / dt, m)?;
    }
    Ok(a)
}

/// Values of K (and M) in the local CSR image; the smallest Jacobian.
fn assemble_matrices<const D: usize, const N: usize, const NF: usize>(
    s: &Diffusion,
) -> (Vec<f64>, Option<Vec<f64>>, f64) {
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let transient = s.dt.is_some();
    let mut kv = vec![0.0; s.pattern.n_values()];
    let mut mv = if transient {
        vec![0.0; s.pattern.n_values()]
    } else {
        Vec::new()
    };
    let mut x = vec![0.0; N * D];
    let mut ke = vec![0.0; N * N];
    let mut me = vec![0.0; N * N];
    let mut min_det = f64::INFINITY;
    for c in 0..mesh.n_cells() {
        let r = mesh.cell_region[c] as usize;
        mesh.cell_coords_into(c, &mut x);
        let det = kernels::cell_matrices(
            &e,
            &x,
            s.coeffs.diffusivity[r],
            s.coeffs.kappa[r],
            &mut ke,
            transient.then_some(&mut me[..]),
        );
        min_det = min_det.min(det);
        s.pattern.add_cell(mesh, c, &ke, &mut kv);
        if transient {
            s.pattern.add_cell(mesh, c, &me, &mut mv);
        }
    }
    // Robin: α ∫ u v on its faces.
    let mut xf = vec![0.0; NF * D];
    let mut kf = vec![0.0; NF * NF];
    let mut lf = vec![0.0; NF];
    for f in 0..mesh.n_faces() {
        for b in &s.bcs {
            if let BcKind::Robin(alpha) = b.kind {
                if b.tags.contains(&mesh.face_tag[f]) {
                    face_coords_into(mesh, f, &mut xf);
                    kernels::face_terms(&face, &xf, alpha, |_| 0.0, Some(&mut kf[..]), &mut lf);
                    s.pattern.add_block(mesh.face(f), &kf, &mut kv);
                }
            }
        }
    }
    (kv, transient.then_some(mv), min_det)
}

fn assemble_load<const D: usize, const N: usize, const NF: usize>(s: &Diffusion, t: f64, f: &mut Vector) -> Result<()> {
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let field = &s.layout.fields[0];
    let mut x = vec![0.0; N * D];
    let mut dofs = vec![0 as Int; N];
    let mut fe = vec![0.0; N];
    for c in 0..mesh.n_cells() {
        let r = mesh.cell_region[c] as usize;
        let src = &s.coeffs.source[r];
        if src.is_constant() && src.eval(&[], 0.0) == 0.0 {
            continue;
        }
        mesh.cell_coords_into(c, &mut x);
        cell_dofs_into(mesh, field, c, &mut dofs);
        kernels::cell_load(&e, &x, |p| src.eval(&p[..D], t), &mut fe);
        f.add_values(&dofs, &fe)?;
    }
    let mut xf = vec![0.0; NF * D];
    let mut fdofs = vec![0 as Int; NF];
    let mut lf = vec![0.0; NF];
    for fc in 0..mesh.n_faces() {
        for b in &s.bcs {
            let alpha = match b.kind {
                BcKind::Dirichlet => continue,
                BcKind::Neumann => 1.0,
                BcKind::Robin(a) => a,
            };
            if b.tags.contains(&mesh.face_tag[fc]) {
                face_coords_into(mesh, fc, &mut xf);
                for (a, &n) in mesh.face(fc).iter().enumerate() {
                    fdofs[a] = field.node_dof[n];
                }
                kernels::face_terms(&face, &xf, 0.0, |p| alpha * b.value.eval(&p[..D], t), None, &mut lf);
                f.add_values(&fdofs, &lf)?;
            }
        }
    }
    Ok(())
}

fn integrate<const D: usize, const N: usize, const NF: usize>(s: &Diffusion, local: &[f64]) -> f64 {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let field = &s.layout.fields[0];
    let mut x = vec![0.0; N * D];
    let mut pos = vec![0 as Int; N];
    let mut g = [[0.0; D]; N];
    let mut total = 0.0;
    for c in 0..mesh.n_cells() {
        mesh.cell_coords_into(c, &mut x);
        cell_local_into(mesh, field, c, &mut pos);
        for q in 0..e.rule.len() {
            let det = e.gradients(q, &x, &mut g);
            let uh: f64 = (0..N).map(|a| e.values[q][a] * local[pos[a] as usize]).sum();
            total += uh * det * e.rule.weights[q];
        }
    }
    total
}

fn error_integrals<const D: usize, const N: usize, const NF: usize>(
    s: &Diffusion,
    local: &[f64],
    exact: &Expr,
    grads: &[Expr],
    t: f64,
) -> (f64, f64) {
    let e = Q1::<D, N>::new(4);
    let mesh = s.mesh;
    let field = &s.layout.fields[0];
    let mut x = vec![0.0; N * D];
    let mut pos = vec![0 as Int; N];
    let mut g = [[0.0; D]; N];
    let (mut l2, mut h1) = (0.0, 0.0);
    for c in 0..mesh.n_cells() {
        mesh.cell_coords_into(c, &mut x);
        cell_local_into(mesh, field, c, &mut pos);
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
