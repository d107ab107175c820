//! A rank-local CSR image of a scalar operator, so element matrices are
//! scattered by table lookup instead of a search per entry.
//!
//! Rows are the local nodes carrying the field. Owned rows hold the full
//! PETSc row (columns from owned and halo cells), so their values can be
//! copied into PETSc's own arrays; ghost rows hold what this rank's cells
//! contribute and are sent to their owners.

use super::dofmap::FieldDofs;
use super::Index;
use crate::mesh::LocalMesh;

pub struct ScalarPattern {
    /// Global row per local node (-1: node without the field).
    pub row_dof: Vec<Index>,
    pub row_start: Vec<usize>,
    /// Global columns, sorted within each row.
    pub cols: Vec<Index>,
    /// Per owned cell, N × N positions relative to each row's start.
    cell_pos: Vec<u8>,
    npc: usize,
    pub n_owned_rows: usize,
}

impl ScalarPattern {
    pub fn build(mesh: &LocalMesh, field: &FieldDofs) -> Result<ScalarPattern, String> {
        assert_eq!(field.ncomp, 1, "ScalarPattern is for one-component fields");
        let npc = mesh.nodes_per_cell();
        let nn = mesh.n_nodes();
        let mut neighbours: Vec<Vec<Index>> = vec![Vec::new(); nn];
        let mut add_cell = |nodes: &[usize], region: u32, owned_rows_only: bool| {
            if !field.lives_on(region) {
                return;
            }
            for &a in nodes {
                if owned_rows_only && a >= mesh.n_owned_nodes {
                    continue;
                }
                for &b in nodes {
                    neighbours[a].push(field.node_dof[b]);
                }
            }
        };
        for c in 0..mesh.n_cells() {
            add_cell(mesh.cell(c), mesh.cell_region[c], false);
        }
        for h in 0..mesh.halo_region.len() {
            add_cell(mesh.halo_cell(h), mesh.halo_region[h], true);
        }
        let mut row_start = vec![0usize; nn + 1];
        let mut cols = Vec::new();
        for (n, nb) in neighbours.iter_mut().enumerate() {
            nb.sort_unstable();
            nb.dedup();
            if nb.len() > 255 {
                return Err(format!(
                    "node {n} has {} neighbours; at most 255 are supported",
                    nb.len()
                ));
            }
            cols.extend_from_slice(nb);
            row_start[n + 1] = cols.len();
        }
        let mut cell_pos = vec![0u8; mesh.n_cells() * npc * npc];
        for c in 0..mesh.n_cells() {
            if !field.lives_on(mesh.cell_region[c]) {
                continue;
            }
            let nodes = mesh.cell(c);
            for (a, &na) in nodes.iter().enumerate() {
                let row = &cols[row_start[na]..row_start[na + 1]];
                for (b, &nb) in nodes.iter().enumerate() {
                    let p = row
                        .binary_search(&field.node_dof[nb])
                        .expect("column in the row's pattern");
                    cell_pos[(c * npc + a) * npc + b] = p as u8;
                }
            }
        }
        Ok(ScalarPattern {
            row_dof: field.node_dof.clone(),
            row_start,
            cols,
            cell_pos,
            npc,
            n_owned_rows: mesh.n_owned_nodes,
        })
    }

    pub fn n_values(&self) -> usize {
        self.cols.len()
    }

    /// values += a dense block over local nodes (found by search; for the
    /// few face terms).
    pub fn add_block(&self, nodes: &[usize], block: &[f64], values: &mut [f64]) {
        let n = nodes.len();
        for (a, &na) in nodes.iter().enumerate() {
            let row = &self.cols[self.row_start[na]..self.row_start[na + 1]];
            for (b, &nb) in nodes.iter().enumerate() {
                let p = row
                    .binary_search(&self.row_dof[nb])
                    .expect("face entries lie in the cell pattern");
                values[self.row_start[na] + p] += block[a * n + b];
            }
        }
    }

    /// values += element matrix `ke` (N × N row-major) of owned cell `c`.
    #[inline]
    pub fn add_cell(&self, mesh: &LocalMesh, c: usize, ke: &[f64], values: &mut [f64]) {
        let n = self.npc;
        let pos = &self.cell_pos[c * n * n..(c + 1) * n * n];
        for (a, &na) in mesh.cell(c).iter().enumerate() {
            let base = self.row_start[na];
            for b in 0..n {
                values[base + pos[a * n + b] as usize] += ke[a * n + b];
            }
        }
    }
}
