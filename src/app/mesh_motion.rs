//! `biofilm run` for mesh-motion cases (`kind = "mesh"`): the pseudo-elastic
//! extension of prescribed boundary displacements, and the quality of the
//! moved mesh.

use super::restart::Resume;
use super::runner::{Advance, Inputs, Plan, Problem};
use super::summary::Results;
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::ale::MeshMotion;
use crate::physics::StepReport;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// A mesh-motion run: one pseudo-elastic solve.
pub(super) struct MeshRun<'a> {
    cx: Inputs<'a>,
    motion: MeshMotion<'a>,
    /// Owned displacements after the solve.
    d: Vec<f64>,
}

impl<'a> MeshRun<'a> {
    pub(super) fn new(cx: Inputs<'a>) -> Result<Self> {
        let ale = &cx.lc.case.ale;
        let motion = MeshMotion::new(&cx.s.mesh, cx.s.layout.clone(), cx.world, ale.poisson, ale.stiffening)?;
        Ok(MeshRun {
            cx,
            motion,
            d: Vec::new(),
        })
    }

    /// Prescribed displacements on the Dirichlet faces, at the reference
    /// positions: (dofs, values).
    fn prescribed(&self) -> Result<(Vec<crate::petsc::Int>, Vec<f64>)> {
        let (lc, mesh, dim) = (self.cx.lc, &self.cx.s.mesh, self.cx.s.mesh.dim);
        let field = &self.cx.s.layout.fields[0];
        let (mut dofs, mut values) = (Vec::new(), Vec::new());
        for (i, b) in lc.case.boundary.iter().enumerate() {
            let vals = if b.values.is_empty() {
                vec![Expr::constant(0.0); dim]
            } else {
                exprs(lc, &format!("boundary[{i}].values"), &b.values)?
            };
            let tags: Vec<u32> = b.tags.iter().filter_map(|t| mesh.boundary_id(t)).collect();
            for f in (0..mesh.n_faces()).filter(|&f| tags.contains(&mesh.face_tag[f])) {
                for &n in mesh.face(f) {
                    for (c, v) in vals.iter().enumerate() {
                        dofs.push(field.node_dof[n] + c as crate::petsc::Int);
                        values.push(v.eval(mesh.node(n), 0.0));
                    }
                }
            }
        }
        Ok((dofs, values))
    }

    /// The worst corner Jacobian of the moved mesh and its worst ratio to
    /// the reference (collective).
    fn quality(&self) -> Result<(f64, f64)> {
        let (mesh, dim) = (&self.cx.s.mesh, self.cx.s.mesh.dim);
        let ghosted = ghost_positions(mesh, self.cx.world, &self.cx.s.layout, &self.d)?;
        let (mut worst_ratio, mut worst_j) = (f64::INFINITY, f64::INFINITY);
        for c in 0..mesh.n_cells() {
            let reference: Vec<&[f64]> = mesh.cell(c).iter().map(|&n| mesh.node(n)).collect();
            let now: Vec<&[f64]> = mesh.cell(c).iter().map(|&n| &ghosted[n * dim..(n + 1) * dim]).collect();
            let j = crate::mesh::corner_jacobian_min(dim, &now);
            worst_j = worst_j.min(j);
            worst_ratio = worst_ratio.min(j / crate::mesh::corner_jacobian_min(dim, &reference));
        }
        let (mut ratio, mut jmin) = (0.0f64, 0.0f64);
        self.cx
            .world
            .all_reduce_into(&worst_ratio, &mut ratio, SystemOperation::min());
        self.cx
            .world
            .all_reduce_into(&worst_j, &mut jmin, SystemOperation::min());
        Ok((jmin, ratio))
    }

    /// Largest nodal error against `verification.exact_displacement`.
    fn error_into(&self, results: &mut Results) -> Result<()> {
        let (lc, mesh, dim) = (self.cx.lc, &self.cx.s.mesh, self.cx.s.mesh.dim);
        let Some(v) = lc
            .case
            .verification
            .as_ref()
            .filter(|v| !v.exact_displacement.is_empty())
        else {
            return Ok(());
        };
        let exact = exprs(lc, "verification.exact_displacement", &v.exact_displacement)?;
        let mut mine = 0.0f64;
        for l in 0..mesh.n_owned_nodes {
            for (i, e) in exact.iter().enumerate() {
                mine = mine.max((self.d[l * dim + i] - e.eval(mesh.node(l), 0.0)).abs());
            }
        }
        let mut err = 0.0f64;
        self.cx.world.all_reduce_into(&mine, &mut err, SystemOperation::max());
        results.set("displacement_max_nodal_error", err);
        Ok(())
    }
}

fn exprs(lc: &crate::case::LoadedCase, key: &str, list: &[String]) -> Result<Vec<Expr>> {
    list.iter()
        .enumerate()
        .map(|(j, v)| lc.expr(&format!("{key}[{j}]"), v).map_err(Error::input))
        .collect()
}

impl Problem for MeshRun<'_> {
    fn plan(&self) -> Plan {
        Plan {
            kind: "mesh",
            transient: false,
            n_steps: 1,
        }
    }

    fn time(&self) -> f64 {
        0.0
    }

    fn columns(&self) -> Vec<String> {
        Vec::new()
    }

    fn step(&mut self, _step: usize) -> Result<Advance> {
        let (dofs, values) = self.prescribed()?;
        self.d = self.motion.solve(&dofs, &values)?;
        let report = StepReport {
            ksp_iterations: vec![self.motion.last_iterations],
            ..StepReport::default()
        };
        let progress = format!("{} iterations", self.motion.last_iterations);
        Ok(Advance {
            report,
            row: Vec::new(),
            progress,
        })
    }

    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()> {
        let (mesh, dim) = (&self.cx.s.mesh, self.cx.s.mesh.dim);
        let moved: Vec<f64> = (0..mesh.n_owned_nodes * dim)
            .map(|k| mesh.coords[k] + self.d[k])
            .collect();
        w.write_geometry(&moved)?;
        w.write_step(0.0, &[("displacement", dim, &self.d)])?;
        Ok(())
    }

    fn save(&self, _r: &mut Record) -> Result<()> {
        Ok(()) // one solve: nothing to continue
    }

    fn restore(&mut self, _res: &Resume, _t: f64) -> Result<()> {
        Ok(())
    }

    fn summarise(&mut self, _series: &TimeSeries, results: &mut Results) -> Result<()> {
        let (jmin, ratio) = self.quality()?;
        info!(
            "mesh motion: {} iterations ({}), worst corner Jacobian {jmin:.3e}, worst ratio to the reference {ratio:.3e}",
            self.motion.last_iterations,
            self.motion.ksp_description()?
        );
        results.set("stiffening", self.cx.lc.case.ale.stiffening);
        results.set("min_corner_jacobian", jmin);
        results.set("min_jacobian_ratio", ratio);
        self.error_into(results)
    }

    fn solver(&self) -> Result<String> {
        self.motion.ksp_description()
    }
}

/// Moved positions of every local node (owned and ghost) from the owned
/// displacements.
fn ghost_positions(
    mesh: &crate::mesh::LocalMesh,
    comm: &SimpleCommunicator,
    layout: &crate::fem::DofLayout,
    owned: &[f64],
) -> Result<Vec<f64>> {
    let dim = mesh.dim;
    let field = &layout.fields[0];
    let mut g = crate::petsc::GhostedVector::new(comm, layout.n_owned, &layout.ghosts)?;
    let start = layout.rank_start;
    g.vector_mut().write(|v| {
        for l in 0..mesh.n_owned_nodes {
            for i in 0..dim {
                v[field.node_dof[l] as usize - start + i] = owned[l * dim + i];
            }
        }
    })?;
    g.update_ghosts()?;
    let mut local = Vec::new();
    g.read_local_into(&mut local)?;
    Ok((0..mesh.n_nodes() * dim)
        .map(|k| {
            let (n, i) = (k / dim, k % dim);
            mesh.coords[k] + local[field.node_local[n] as usize + i]
        })
        .collect())
}
