//! `biofilm run` for mesh-motion cases (`kind = "mesh"`): the pseudo-elastic
//! extension of prescribed boundary displacements, and the quality of the
//! moved mesh.

use super::{Output, Setup};
use crate::case::LoadedCase;
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::info;
use crate::io::FieldWriter;
use crate::physics::ale::MeshMotion;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::time::Instant;

pub(super) fn run(
    lc: &LoadedCase,
    s: &Setup,
    out: &mut Output,
    setup_seconds: f64,
    world: &SimpleCommunicator,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let (mesh, dim) = (&s.mesh, s.mesh.dim);
    let exprs = |key: &str, list: &[String]| -> Result<Vec<Expr>> {
        list.iter()
            .enumerate()
            .map(|(j, v)| lc.expr(&format!("{key}[{j}]"), v).map_err(Error::input))
            .collect()
    };
    // Prescribed displacements on the Dirichlet faces, at the reference positions.
    let field = &s.layout.fields[0];
    let (mut dofs, mut values) = (Vec::new(), Vec::new());
    for (i, b) in lc.case.boundary.iter().enumerate() {
        let vals = if b.values.is_empty() {
            vec![Expr::constant(0.0); dim]
        } else {
            exprs(&format!("boundary[{i}].values"), &b.values)?
        };
        let tags: Vec<u32> = b.tags.iter().filter_map(|t| mesh.boundary_id(t)).collect();
        for f in 0..mesh.n_faces() {
            if tags.contains(&mesh.face_tag[f]) {
                for &n in mesh.face(f) {
                    for (c, v) in vals.iter().enumerate() {
                        dofs.push(field.node_dof[n] + c as crate::petsc::Int);
                        values.push(v.eval(mesh.node(n), 0.0));
                    }
                }
            }
        }
    }
    let ale = &lc.case.ale;
    let t0 = Instant::now();
    let mut motion = MeshMotion::new(mesh, s.layout.clone(), world, ale.poisson, ale.stiffening)?;
    let out_dir = &out.open(lc)?;
    let d = motion.solve(&dofs, &values)?;
    let solve_seconds = t0.elapsed().as_secs_f64();
    // Moved owned coordinates; quality over this rank's cells needs the
    // ghost nodes too, so rebuild local positions from the owned ones.
    let no = mesh.n_owned_nodes;
    let moved: Vec<f64> = (0..no * dim).map(|k| mesh.coords[k] + d[k]).collect();
    let ghosted = ghost_positions(mesh, world, &s.layout, &d)?;
    let (mut worst_ratio, mut worst_j) = (f64::INFINITY, f64::INFINITY);
    for c in 0..mesh.n_cells() {
        let reference: Vec<&[f64]> = mesh.cell(c).iter().map(|&n| mesh.node(n)).collect();
        let now: Vec<&[f64]> = mesh.cell(c).iter().map(|&n| &ghosted[n * dim..(n + 1) * dim]).collect();
        let j = crate::mesh::corner_jacobian_min(dim, &now);
        worst_j = worst_j.min(j);
        worst_ratio = worst_ratio.min(j / crate::mesh::corner_jacobian_min(dim, &reference));
    }
    let (mut ratio, mut jmin) = (0.0f64, 0.0f64);
    world.all_reduce_into(&worst_ratio, &mut ratio, SystemOperation::min());
    world.all_reduce_into(&worst_j, &mut jmin, SystemOperation::min());
    info!(
        "mesh motion: {} iterations ({}), worst corner Jacobian {jmin:.3e}, worst ratio to the reference {ratio:.3e}",
        motion.last_iterations,
        motion.ksp_description()?
    );
    if lc.case.output.fields {
        let mut w = FieldWriter::create(out_dir, mesh, world)?;
        w.write_geometry(&moved)?;
        w.write_step(0.0, &[("displacement", dim, &d)])?;
    }
    let mut summary = json!({
        "case": lc.file(),
        "problem": "mesh",
        "dim": dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "dofs": s.layout.n_global,
        "stiffening": ale.stiffening,
        "ksp_iterations": motion.last_iterations,
        "min_corner_jacobian": jmin,
        "min_jacobian_ratio": ratio,
        "solver": motion.ksp_description()?,
    });
    if let Some(v) = &lc.case.verification {
        if !v.exact_displacement.is_empty() {
            let exact = exprs("verification.exact_displacement", &v.exact_displacement)?;
            let mut mine = 0.0f64;
            for l in 0..no {
                for (i, e) in exact.iter().enumerate() {
                    mine = mine.max((d[l * dim + i] - e.eval(mesh.node(l), 0.0)).abs());
                }
            }
            let mut err = 0.0f64;
            world.all_reduce_into(&mine, &mut err, SystemOperation::max());
            summary["displacement_max_nodal_error"] = json!(err);
        }
    }
    summary["wall_time"] =
        json!({ "setup": setup_seconds, "solve": solve_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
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
