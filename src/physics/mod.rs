//! One module per physical field.

/// `f::<2, 4, …>(args)` on a 2D mesh (quadrilaterals, 4 nodes), else
/// `f::<3, 8, …>(args)` (hexahedra, 8 nodes); the further const arguments
/// of each dimension follow, e.g. `by_dim!(dim, f(a, b); 2, 12; 4, 32)`.
macro_rules! by_dim {
    ($dim:expr, $f:ident ( $($arg:expr),* $(,)? ); $($c2:expr),+ ; $($c3:expr),+ $(,)?) => {
        if $dim == 2 { $f::<2, 4, $($c2),+>($($arg),*) } else { $f::<3, 8, $($c3),+>($($arg),*) }
    };
}
pub(crate) use by_dim;

pub mod ale;
pub mod fluid;
pub mod growth;
pub mod kinetics;
pub mod materials;
pub mod solid;
pub mod transport;

use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::fem::{DofLayout, FieldDofs};
use crate::mesh::LocalMesh;
use crate::petsc::{GhostedVector, Int, NullSpace, Vector};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// What every field's solver is built on: this rank's part of the mesh,
/// the numbering of its unknowns and the communicator of the run.
pub struct Discrete<'m> {
    pub mesh: &'m LocalMesh,
    pub layout: DofLayout,
    pub comm: &'m SimpleCommunicator,
}

/// A prescribed mesh motion m(X, t) (one expression per component; none:
/// the mesh stays put): the positions X + m(X, t) into `x_new` and the grid
/// velocity (x_new − x_old)/Δt into `grid_velocity` (zero when steady or
/// fixed), so that a uniform field stays uniform on any motion.
pub(crate) fn prescribed_motion(
    mesh: &LocalMesh,
    motion: Option<&[Expr]>,
    (t, dt): (f64, Option<f64>),
    x_old: &[f64],
    x_new: &mut [f64],
    grid_velocity: &mut [f64],
) {
    let d = mesh.dim;
    for n in 0..mesh.n_nodes() {
        let xref = mesh.node(n);
        for i in 0..d {
            let k = n * d + i;
            x_new[k] = xref[i] + motion.map_or(0.0, |m| m[i].eval(xref, t));
            grid_velocity[k] = match dt {
                Some(dt) if motion.is_some() => (x_new[k] - x_old[k]) / dt,
                _ => 0.0,
            };
        }
    }
}

/// The SNES tolerances of `[solver]`: relative `newton_rtol` and
/// `newton_max_iterations`, with the absolute floor `atol` of the field.
pub(crate) fn newton_tolerances(solver: &crate::case::Solver, atol: f64) -> crate::petsc::Tolerances {
    crate::petsc::Tolerances {
        rtol: solver.newton_rtol,
        atol,
        max_it: solver.newton_max_iterations,
    }
}

/// Mesh ids of boundary tags (names the case layer has checked against
/// the mesh).
pub(crate) fn tag_ids(mesh: &LocalMesh, tags: &[String]) -> Vec<u32> {
    tags.iter()
        .map(|t| mesh.boundary_id(t).expect("tags validated against the mesh"))
        .collect()
}

/// Sum a local (owned then ghost) vector into a distributed one.
pub(crate) fn local_to_global(comm: &SimpleCommunicator, layout: &DofLayout, local: &[f64]) -> Result<Vector> {
    let mut v = Vector::new(comm, layout.n_owned)?;
    local_to_global_into(layout, local, &mut v)?;
    Ok(v)
}

/// [`local_to_global`] into an existing vector of the layout (its values
/// are replaced).
pub(crate) fn local_to_global_into(layout: &DofLayout, local: &[f64], v: &mut Vector) -> Result<()> {
    let n = layout.n_owned;
    v.write(|a| a.copy_from_slice(&local[..n]))?;
    v.add_values(&layout.ghosts, &local[n..])?;
    v.assemble()?;
    Ok(())
}

/// The owned rows (global indices, sorted) among the dofs `dofs` that any
/// rank names, e.g. the constrained dofs of its boundary faces.
pub(crate) fn owned_rows_among(comm: &SimpleCommunicator, layout: &DofLayout, dofs: &[Int]) -> Result<Vec<Int>> {
    let mut marker = Vector::new(comm, layout.n_owned)?;
    marker.set_all(0.0)?;
    marker.set_values(dofs, &vec![1.0; dofs.len()])?;
    marker.assemble()?;
    let start = layout.rank_start as Int;
    Ok(marker.read(|v| {
        v.iter()
            .enumerate()
            .filter(|(_, &x)| x != 0.0)
            .map(|(i, _)| start + i as Int)
            .collect()
    })?)
}

/// Zero the owned `rows` (global indices) of `v`; `start` is the rank's first row.
pub(crate) fn zero_rows(v: &mut Vector, rows: &[Int], start: usize) -> Result<()> {
    v.write(|a| {
        for &r in rows {
            a[r as usize - start] = 0.0;
        }
    })?;
    Ok(())
}

/// What one nonlinear solve (a time step, a load step, a steady solve) did:
/// the same for every field.
#[derive(Debug, Clone, Default)]
pub struct StepReport {
    pub newton_iterations: usize,
    /// Krylov iterations of each Newton iteration's linear solve.
    pub ksp_iterations: Vec<usize>,
    /// |F| at each Newton iteration, from the first.
    pub residuals: Vec<f64>,
    /// Times the step was cut after a solver failure (FSI).
    pub cuts: usize,
    /// LU factorisations done and Jacobians assembled (FSI: fewer than the
    /// Newton iterations when they are kept).
    pub factorisations: usize,
    pub jacobians: usize,
    /// Wall seconds (this rank) in residual assembly, Jacobian assembly
    /// and linear solves (factorisation included).
    pub residual_seconds: f64,
    pub jacobian_seconds: f64,
    pub solve_seconds: f64,
}

impl StepReport {
    /// The counts and |F| history of a SNES solve.
    pub fn of_solve(outcome: crate::petsc::SnesOutcome) -> StepReport {
        StepReport {
            newton_iterations: outcome.iterations,
            ksp_iterations: outcome.linear_per_iteration,
            residuals: outcome.residuals,
            ..StepReport::default()
        }
    }

    pub fn ksp_total(&self) -> usize {
        self.ksp_iterations.iter().sum()
    }

    pub fn ksp_max(&self) -> usize {
        self.ksp_iterations.iter().copied().max().unwrap_or(0)
    }

    /// The last |F| relative to the first (0 for an exact start).
    pub fn relative_residual(&self) -> f64 {
        match (self.residuals.first(), self.residuals.last()) {
            (Some(&f0), Some(&fl)) if f0 > 0.0 => fl / f0,
            _ => 0.0,
        }
    }
}

/// Whether `mine` holds on every rank (collective). Every branch that
/// leads into collective work must be taken on all ranks or on none.
pub(crate) fn on_every_rank(comm: &SimpleCommunicator, mine: bool) -> bool {
    let mut all = 0u8;
    comm.all_reduce_into(&u8::from(mine), &mut all, SystemOperation::min());
    all != 0
}

/// The values of constrained (Dirichlet) dofs for this rank's owned
/// constrained `rows`, from (global dof, value) entries of its faces.
pub(crate) fn owned_values_of(rows: &[Int], idx: &[Int], val: &[f64]) -> Vec<f64> {
    let by_dof: std::collections::HashMap<Int, f64> = idx.iter().copied().zip(val.iter().copied()).collect();
    rows.iter().map(|r| by_dof.get(r).copied().unwrap_or(0.0)).collect()
}

/// `x` with the values `g` on the owned constrained `rows`: the unknowns
/// that those rows eliminate (residuals are evaluated there).
pub(crate) fn impose_rows(x: &mut Vector, rows: &[Int], g: &[f64], start: usize) -> Result<()> {
    x.write(|a| {
        for (&r, &v) in rows.iter().zip(g) {
            a[r as usize - start] = v;
        }
    })?;
    Ok(())
}

/// The iterate `x` with the values `g` on the owned constrained `rows`, in
/// the ghosted `state` (ghosts updated); its local values.
pub(crate) fn constrained_local(
    state: &mut GhostedVector,
    x: &Vector,
    rows: (&[Int], &[f64]),
    start: usize,
) -> Result<Vec<f64>> {
    let mut local = Vec::new();
    constrained_local_into(state, x, rows, start, &mut local)?;
    Ok(local)
}

/// [`constrained_local`] into a buffer the caller keeps between calls.
pub(crate) fn constrained_local_into(
    state: &mut GhostedVector,
    x: &Vector,
    (rows, g): (&[Int], &[f64]),
    start: usize,
    local: &mut Vec<f64>,
) -> Result<()> {
    state.vector_mut().copy_from(x)?;
    impose_rows(state.vector_mut(), rows, g, start)?;
    state.update_ghosts()?;
    state.read_local_into(local)?;
    Ok(())
}

/// The force the flagged nodes `on` exert on the fluid: −Σ R over their
/// velocity rows of the distributed residual `r`, summed over ranks.
pub(crate) fn reaction_force(
    comm: &SimpleCommunicator,
    r: &Vector,
    (velocity, start): (&FieldDofs, usize),
    on: &[bool],
    d: usize,
) -> Result<Vec<f64>> {
    let mine: Vec<f64> = r.read(|v| {
        let mut s = vec![0.0; d];
        for (n, _) in on.iter().enumerate().filter(|(_, &b)| b) {
            for i in 0..d {
                s[i] -= v[velocity.node_dof[n] as usize - start + i];
            }
        }
        s
    })?;
    let mut total = vec![0.0; d];
    comm.all_reduce_into(&mine[..], &mut total[..], SystemOperation::sum());
    Ok(total)
}

/// The residual of the constrained rows: f = x − g there. Together with
/// identity rows and columns in the Jacobian (and residuals evaluated at
/// the imposed values), the Jacobian is the residual's exact derivative.
pub(crate) fn constraint_residual(f: &mut Vector, x: &Vector, rows: &[Int], g: &[f64], start: usize) -> Result<()> {
    let xs: Vec<f64> = x.read(|a| rows.iter().map(|&r| a[r as usize - start]).collect())?;
    f.write(|a| {
        for ((&r, &v), xv) in rows.iter().zip(g).zip(xs) {
            a[r as usize - start] = xv - v;
        }
    })?;
    Ok(())
}

/// The `ncomp` values at the owned node closest to `point` (owned nodes have
/// coordinates `coords`, node-major) and that node's distance; all ranks
/// get the same answer (the lowest rank wins a tie).
pub(crate) fn nearest_node_value(
    comm: &SimpleCommunicator,
    dim: usize,
    coords: &[f64],
    values: &[f64],
    ncomp: usize,
    point: &[f64],
) -> (Vec<f64>, f64) {
    let mut best = (f64::INFINITY, 0usize);
    for (n, x) in coords.chunks(dim).enumerate() {
        let dist = x.iter().zip(point).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        if dist < best.0 {
            best = (dist, n);
        }
    }
    let mut global_best = 0.0f64;
    comm.all_reduce_into(&best.0, &mut global_best, SystemOperation::min());
    let mine = if best.0 == global_best { comm.rank() } else { i32::MAX };
    let mut owner = 0i32;
    comm.all_reduce_into(&mine, &mut owner, SystemOperation::min());
    let mut value = vec![0.0; ncomp];
    if comm.rank() == owner {
        value.copy_from_slice(&values[best.1 * ncomp..(best.1 + 1) * ncomp]);
    }
    comm.process_at_rank(owner).broadcast_into(&mut value[..]);
    (value, global_best)
}

/// Rigid-body modes of the vector field 0 of `layout` (D components per
/// node) from the owned node coordinates: the near-null space for GAMG.
pub(crate) fn rigid_body_modes(comm: &SimpleCommunicator, mesh: &LocalMesh, layout: &DofLayout) -> Result<NullSpace> {
    let dim = mesh.dim;
    let mut coords = Vector::new(comm, layout.n_owned)?;
    let field = &layout.fields[0];
    let start = layout.rank_start;
    coords.write(|v| {
        for l in 0..mesh.n_owned_nodes {
            let d = field.node_dof[l];
            if d >= 0 {
                for i in 0..dim {
                    v[d as usize - start + i] = mesh.node(l)[i];
                }
            }
        }
    })?;
    coords.set_block_size(dim)?;
    Ok(NullSpace::rigid_body(&coords)?)
}

/// The faces tagged with one of `tags`, each with the coordinate axis it is
/// normal to: slip conditions hold that velocity (or displacement)
/// component at zero, so they need axis-aligned faces.
pub(crate) fn axis_aligned_faces(mesh: &LocalMesh, tags: &[u32], file: &str) -> Result<Vec<(usize, usize)>> {
    let d = mesh.dim;
    let mut out = Vec::new();
    for f in (0..mesh.n_faces()).filter(|&f| tags.contains(&mesh.face_tag[f])) {
        let nodes = mesh.face(f);
        let x0 = mesh.node(nodes[0]);
        // The axis along which every node of the face has the same coordinate.
        let axis = (0..d).find(|&i| {
            nodes
                .iter()
                .all(|&n| (mesh.node(n)[i] - x0[i]).abs() <= 1e-10 * (1.0 + x0[i].abs()))
        });
        match axis {
            Some(i) => out.push((f, i)),
            None => {
                return Err(Error::input(format!(
                    "{file}: boundary `{}`: slip needs faces aligned with the coordinate axes; use dirichlet or neumann there",
                    mesh.boundaries[mesh.face_tag[f] as usize]
                )))
            }
        }
    }
    Ok(out)
}

/// The block pair ("rows/cols") of `verification.perturb_jacobian` as
/// indices into `names`, with the factor 1e-3.
pub(crate) fn jacobian_perturbation(case: &crate::case::Case, names: &[String]) -> Result<Option<(usize, usize, f64)>> {
    let Some(spec) = case.verification.as_ref().and_then(|v| v.perturb_jacobian.as_ref()) else {
        return Ok(None);
    };
    let find = |n: &str| names.iter().position(|b| b == n.trim());
    match spec.split_once('/').map(|(r, c)| (find(r), find(c))) {
        Some((Some(r), Some(c))) => Ok(Some((r, c, 1e-3))),
        _ => Err(crate::error::Error::input(format!(
            "verification.perturb_jacobian: `{}` is not \"rows/cols\" of the blocks {}",
            crate::error::clip(spec, 40),
            names.join(", ")
        ))),
    }
}

/// Block errors as a summary object {"rows/cols": error}.
pub(crate) fn block_errors_json(errors: &[crate::petsc::jacobian_check::BlockError]) -> serde_json::Value {
    let map: serde_json::Map<String, serde_json::Value> = errors
        .iter()
        .map(|e| (format!("{}/{}", e.rows, e.cols), serde_json::json!(e.error)))
        .collect();
    serde_json::Value::Object(map)
}

/// The block of every owned unknown: its field (`split` refines a field's
/// node into a second block, e.g. the displacement of the structure and of
/// the fluid mesh).
pub(crate) fn owned_blocks(
    mesh: &LocalMesh,
    layout: &DofLayout,
    names: &[&str],
    block: impl Fn(usize, usize) -> usize,
) -> crate::petsc::jacobian_check::Blocks {
    let mut of_owned = vec![0usize; layout.n_owned];
    let start = layout.rank_start;
    for (fi, f) in layout.fields.iter().enumerate() {
        for n in 0..mesh.n_owned_nodes {
            if f.node_dof[n] >= 0 {
                for c in 0..f.ncomp {
                    of_owned[f.node_dof[n] as usize - start + c] = block(fi, n);
                }
            }
        }
    }
    crate::petsc::jacobian_check::Blocks {
        of_owned,
        names: names.iter().map(|s| s.to_string()).collect(),
    }
}
