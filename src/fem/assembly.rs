//! Gathering cell data for element kernels and scattering the results.

use super::dofmap::FieldDofs;
use super::Index;
use super::Q1;
use crate::mesh::{LocalMesh, Mesh, MeshView};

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

/// ∫ v dΩ of the nodal Q1 field `values` over each cell region of the
/// whole serial `mesh` (indexed like `mesh.regions`), with its nodes at
/// `coords` (`n_nodes × dim`; the mesh's own or moved ones). Exact for a
/// Q1 field on parallelogram cells.
pub fn region_integrals_of_nodal_field(mesh: &Mesh, coords: &[f64], values: &[f64]) -> Vec<f64> {
    region_integrals_in(&mesh.view(), coords, values)
}

/// [`region_integrals_of_nodal_field`] over the cells of `view` (a rank's
/// owned cells, by local node, for a sum over ranks).
pub fn region_integrals_in(view: &MeshView, coords: &[f64], values: &[f64]) -> Vec<f64> {
    match view.dim {
        2 => integrals_in::<2, 4>(view, coords, values),
        _ => integrals_in::<3, 8>(view, coords, values),
    }
}

fn integrals_in<const D: usize, const N: usize>(mesh: &MeshView, coords: &[f64], values: &[f64]) -> Vec<f64> {
    let e = Q1::<D, N>::new(2);
    let (mut x, mut grads) = ([0.0; 24], [[0.0; D]; N]);
    let mut by_region = vec![0.0; mesh.regions.len()];
    for c in 0..mesh.n_cells() {
        let nodes = mesh.cell(c);
        for (a, &n) in nodes.iter().enumerate() {
            x[a * D..(a + 1) * D].copy_from_slice(&coords[n * D..(n + 1) * D]);
        }
        for q in 0..e.rule.len() {
            let det = e.gradients(q, &x[..N * D], &mut grads);
            let v: f64 = nodes.iter().zip(&e.values[q]).map(|(&n, w)| w * values[n]).sum();
            by_region[mesh.cell_region[c] as usize] += v * det * e.rule.weights[q];
        }
    }
    by_region
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{self, Axis, BlockSpec};

    /// A bilinear field over a sheared box: the integral is known in closed form.
    #[test]
    fn the_integral_of_a_bilinear_field_is_exact_on_a_sheared_mesh() {
        let spec = BlockSpec {
            axes: vec![Axis::uniform(0.0, 2.0, 4), Axis::uniform(0.0, 1.0, 3)],
            refine: 0,
            default_region: "fluid".into(),
            regions: Vec::new(),
            holes: Vec::new(),
            interface_name: "interface".into(),
        };
        let mesh = generator::build(&spec);
        // x' = x + 0.3 y (area unchanged, 2), v = 1 + x + 2y at the
        // original coordinates: ∫ over [0,2]×[0,1] = 2 + 2 + 2 = 6.
        let moved: Vec<f64> = mesh.coords.chunks(2).flat_map(|p| [p[0] + 0.3 * p[1], p[1]]).collect();
        let v: Vec<f64> = mesh.coords.chunks(2).map(|p| 1.0 + p[0] + 2.0 * p[1]).collect();
        let total = |coords: &[f64]| -> f64 { region_integrals_of_nodal_field(&mesh, coords, &v).iter().sum() };
        let (on_box, sheared) = (total(&mesh.coords), total(&moved));
        assert!((on_box - 6.0).abs() <= 1e-13, "{on_box}");
        assert!((sheared - 6.0).abs() <= 1e-13, "{sheared}");
        // Stretched in y by 2: twice the integral.
        let stretched: Vec<f64> = mesh.coords.chunks(2).flat_map(|p| [p[0], 2.0 * p[1]]).collect();
        assert!((total(&stretched) - 12.0).abs() <= 1e-12);
    }
}
