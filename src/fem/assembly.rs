//! Gathering cell data for element kernels and scattering the results.

use super::dofmap::FieldDofs;
use super::Index;
use crate::mesh::LocalMesh;

/// Global dof indices of `field` on the nodes of cell `c` (component-
/// interleaved; -1 where a node does not carry the field, which PETSc skips).
#[inline]
pub fn cell_dofs_into(mesh: &LocalMesh, field: &FieldDofs, c: usize, dofs: &mut [Index]) {
    interleave_into(mesh.cell(c), &field.node_dof, field.ncomp, dofs);
}

/// Local-vector positions of `field` on the nodes of cell `c`.
#[inline]
pub fn cell_local_into(mesh: &LocalMesh, field: &FieldDofs, c: usize, pos: &mut [Index]) {
    interleave_into(mesh.cell(c), &field.node_local, field.ncomp, pos);
}

/// `first[n] + k` for the components `k < nc` of every node `n` of `nodes`,
/// component-interleaved; -1 where `first[n]` is negative (no such field).
#[inline]
fn interleave_into(nodes: &[usize], first: &[Index], nc: usize, out: &mut [Index]) {
    for (a, &n) in nodes.iter().enumerate() {
        let base = first[n];
        for k in 0..nc {
            out[a * nc + k] = if base < 0 { -1 } else { base + k as Index };
        }
    }
}

/// Face node coordinates and the outward unit-normal orientation sign
/// (+1 when the face's node order already points out of its cell).
pub fn face_coords_into(mesh: &LocalMesh, f: usize, x: &mut [f64]) {
    let d = mesh.dim;
    for (a, &n) in mesh.face(f).iter().enumerate() {
        x[a * d..(a + 1) * d].copy_from_slice(mesh.node(n));
    }
}

/// +1 if `normal` at `point` points away from the centroid of the face's cell.
pub fn outward_sign(mesh: &LocalMesh, f: usize, point: &[f64; 3], normal: &[f64; 3]) -> f64 {
    let c = mesh.face_cell[f];
    let d = mesh.dim;
    let mut centroid = [0.0; 3];
    for &n in mesh.cell(c) {
        for i in 0..d {
            centroid[i] += mesh.coords[n * d + i];
        }
    }
    let npc = mesh.nodes_per_cell() as f64;
    let mut dot = 0.0;
    for i in 0..d {
        dot += (point[i] - centroid[i] / npc) * normal[i];
    }
    if dot >= 0.0 {
        1.0
    } else {
        -1.0
    }
}
