//! Sloughing between growth steps: a connected piece of biofilm whose
//! attachment to the substratum carries a larger mean traction than
//! `detachment.attachment_strength` (or that touches the substratum no
//! more) leaves whole: its cells become fluid, and Γ is where the rest of
//! the biofilm meets the fluid. The traction is that of the biofilm's
//! Cauchy stress at the end of the inner loop, at the centre of each cell
//! on the substratum, on the substratum's normal.

use super::*;
use crate::fem::Q1;
use crate::mesh::{cell_faces, face_key, nodes_per_cell};
use crate::physics::materials::{plus_identity, Law};
use std::collections::{BTreeSet, HashMap};

/// A connected piece of biofilm and how it is held.
pub(super) struct Piece {
    cells: Vec<usize>,
    /// Area (3D) or length (2D) of its faces on the substratum.
    attachment: f64,
    /// Mean |σ n| over those faces (Pa).
    traction: f64,
}

impl Piece {
    fn overloaded(&self, strength: f64) -> bool {
        self.attachment == 0.0 || self.traction > strength
    }
}

/// The pieces of biofilm of `st.mesh` with the traction on their
/// attachment, from the structure's `displacement` at the end of the
/// inner loop that ran on `st.mesh`.
pub(super) fn pieces(
    lc: &LoadedCase,
    st: &State,
    is_biofilm: &[bool],
    substratum: &[u32],
    displacement: &[f64],
) -> Vec<Piece> {
    let mesh = &st.mesh;
    let laws: Vec<Option<Law>> = mesh
        .regions
        .iter()
        .map(|r| {
            lc.case.materials[r]
                .law
                .map(|_| Law::of_material(&lc.case.materials[r]))
        })
        .collect();
    let on_substratum = attachment_faces(mesh, substratum);
    components(mesh, is_biofilm)
        .into_iter()
        .map(|cells| {
            let (mut area, mut load) = (0.0, 0.0);
            for &c in &cells {
                // A cell without a solid law carries no stress.
                let (Some(faces), Some(law)) = (on_substratum.get(&c), laws[mesh.cell_region[c] as usize]) else {
                    continue;
                };
                let sigma = cell_cauchy(mesh, c, displacement, &law);
                for &f in faces {
                    let (a, n) = face_normal(mesh, f, c);
                    let t: Vec<f64> = (0..mesh.dim)
                        .map(|i| (0..mesh.dim).map(|j| sigma[i][j] * n[j]).sum())
                        .collect();
                    area += a;
                    load += a * t.iter().map(|v| v * v).sum::<f64>().sqrt();
                }
            }
            Piece {
                cells,
                attachment: area,
                traction: if area > 0.0 { load / area } else { 0.0 },
            }
        })
        .collect()
}

/// The largest mean attachment traction of `pieces` (0 without any).
pub(super) fn largest_traction(pieces: &[Piece]) -> f64 {
    pieces.iter().map(|p| p.traction).fold(0.0, f64::max)
}

/// Remove the pieces that fail under `strength` from `st` (their cells
/// become the fluid region `fluid`); the record of what left, or `None`.
pub(super) fn slough(
    st: &mut State,
    pieces: &[Piece],
    strength: f64,
    is_biofilm: &[bool],
    fluid: u32,
) -> Option<serde_json::Value> {
    let failed: Vec<&Piece> = pieces.iter().filter(|p| p.overloaded(strength)).collect();
    if failed.is_empty() {
        return None;
    }
    let phi = st
        .whole
        .as_ref()
        .and_then(|w| w.phi.clone())
        .expect("gathered for the whole-mesh steps");
    let ones = vec![1.0; st.mesh.n_nodes()];
    let biofilm_total = |m: &Mesh, v: &[f64]| -> f64 {
        let by_region = crate::fem::assembly::region_integrals_of_nodal_field(m, &m.coords, v);
        by_region
            .iter()
            .zip(is_biofilm)
            .filter(|(_, b)| **b)
            .map(|(x, _)| x)
            .sum()
    };
    let (volume, substrate) = (biofilm_total(&st.mesh, &ones), biofilm_total(&st.mesh, &phi));
    let cells: BTreeSet<usize> = failed.iter().flat_map(|p| p.cells.iter().copied()).collect();
    for &c in &cells {
        st.mesh.cell_region[c] = fluid;
    }
    retag_interface(&mut st.mesh, st.interface_tag, is_biofilm);
    st.topology_changed = true;
    st.mesh_changed();
    let (volume_after, substrate_after) = (biofilm_total(&st.mesh, &ones), biofilm_total(&st.mesh, &phi));
    info!(
        "detachment after growth step {}: {} piece(s), {} cells, volume {:.4e}, substrate {:.4e} mol (mean attachment traction up to {:.4e} Pa, strength {strength:.4e} Pa)",
        st.step,
        failed.len(),
        cells.len(),
        volume - volume_after,
        substrate - substrate_after,
        failed.iter().map(|p| p.traction).fold(0.0, f64::max)
    );
    Some(json!({
        "after_growth_step": st.step,
        "t_bio": st.t_bio,
        "pieces": failed.len(),
        "cells": cells.len(),
        "volume": volume - volume_after,
        "substrate": substrate - substrate_after,
        "attachment_traction": failed.iter().map(|p| p.traction).collect::<Vec<_>>(),
        "attachment_strength": strength,
        "biofilm_volume_left": volume_after,
    }))
}

/// Whether any biofilm cell is left.
pub(super) fn any_biofilm(mesh: &Mesh, is_biofilm: &[bool]) -> bool {
    mesh.cell_region.iter().any(|&r| is_biofilm[r as usize])
}

/// The biofilm cells grouped into pieces connected through faces.
fn components(mesh: &Mesh, is_biofilm: &[bool]) -> Vec<Vec<usize>> {
    let biofilm = |c: usize| is_biofilm[mesh.cell_region[c] as usize];
    let mut by_face: HashMap<[usize; 4], Vec<usize>> = HashMap::new();
    for c in (0..mesh.n_cells()).filter(|&c| biofilm(c)) {
        for f in cell_faces(mesh.dim) {
            let nodes: Vec<usize> = f.iter().map(|&l| mesh.cell(c)[l]).collect();
            by_face.entry(face_key(&nodes)).or_default().push(c);
        }
    }
    let mut neighbours: HashMap<usize, Vec<usize>> = HashMap::new();
    for cs in by_face.values().filter(|cs| cs.len() == 2) {
        neighbours.entry(cs[0]).or_default().push(cs[1]);
        neighbours.entry(cs[1]).or_default().push(cs[0]);
    }
    let mut seen = vec![false; mesh.n_cells()];
    let mut pieces = Vec::new();
    for start in (0..mesh.n_cells()).filter(|&c| biofilm(c)) {
        if seen[start] {
            continue;
        }
        let (mut piece, mut todo) = (Vec::new(), vec![start]);
        seen[start] = true;
        while let Some(c) = todo.pop() {
            piece.push(c);
            for &n in neighbours.get(&c).map_or(&[][..], Vec::as_slice) {
                if !seen[n] {
                    seen[n] = true;
                    todo.push(n);
                }
            }
        }
        piece.sort_unstable();
        pieces.push(piece);
    }
    pieces
}

/// Per cell, its tagged faces on the substratum.
fn attachment_faces(mesh: &Mesh, substratum: &[u32]) -> HashMap<usize, Vec<usize>> {
    let mut out: HashMap<usize, Vec<usize>> = HashMap::new();
    for f in (0..mesh.n_faces()).filter(|&f| substratum.contains(&mesh.face_tag[f])) {
        out.entry(mesh.face_cell[f]).or_default().push(f);
    }
    out
}

/// Γ after cells changed region: every face between a biofilm and a
/// fluid cell tagged `interface`, in the biofilm cell's node order, and no
/// other.
fn retag_interface(mesh: &mut Mesh, interface: u32, is_biofilm: &[bool]) {
    let npf = crate::mesh::nodes_per_face(mesh.dim);
    let keep: Vec<usize> = (0..mesh.n_faces()).filter(|&f| mesh.face_tag[f] != interface).collect();
    let (mut faces, mut tags, mut owners) = (Vec::new(), Vec::new(), Vec::new());
    for &f in &keep {
        faces.extend_from_slice(mesh.face(f));
        tags.push(mesh.face_tag[f]);
        owners.push(mesh.face_cell[f]);
    }
    let mut by_face: HashMap<[usize; 4], Vec<(usize, usize)>> = HashMap::new();
    for c in 0..mesh.n_cells() {
        for (lf, f) in cell_faces(mesh.dim).iter().enumerate() {
            let nodes: Vec<usize> = f.iter().map(|&l| mesh.cell(c)[l]).collect();
            by_face.entry(face_key(&nodes)).or_default().push((c, lf));
        }
    }
    let mut pairs: Vec<&Vec<(usize, usize)>> = by_face.values().filter(|v| v.len() == 2).collect();
    pairs.sort_unstable();
    for cs in pairs {
        let side = |k: usize| is_biofilm[mesh.cell_region[cs[k].0] as usize];
        if side(0) == side(1) {
            continue;
        }
        let (c, lf) = if side(0) { cs[0] } else { cs[1] };
        faces.extend(cell_faces(mesh.dim)[lf].iter().map(|&l| mesh.cell(c)[l]));
        tags.push(interface);
        owners.push(c);
    }
    debug_assert_eq!(faces.len(), tags.len() * npf);
    mesh.faces = faces;
    mesh.face_tag = tags;
    mesh.face_cell = owners;
}

/// The Cauchy stress at the centre of cell `c` for the nodal displacement
/// `u` (n × dim) of its reference configuration, in a 3 × 3 array.
fn cell_cauchy(mesh: &Mesh, c: usize, u: &[f64], law: &Law) -> [[f64; 3]; 3] {
    match mesh.dim {
        2 => cauchy::<2, 4>(mesh, c, u, law),
        _ => cauchy::<3, 8>(mesh, c, u, law),
    }
}

fn cauchy<const D: usize, const N: usize>(mesh: &Mesh, c: usize, u: &[f64], law: &Law) -> [[f64; 3]; 3] {
    let e = Q1::<D, N>::new(1);
    let (mut x, mut grads) = ([0.0; 24], [[0.0; D]; N]);
    let nodes = mesh.cell(c);
    debug_assert_eq!(nodes.len(), nodes_per_cell(D));
    for (a, &n) in nodes.iter().enumerate() {
        x[a * D..(a + 1) * D].copy_from_slice(mesh.node(n));
    }
    e.gradients(0, &x[..N * D], &mut grads);
    let mut h = [[0.0; D]; D];
    for (a, &n) in nodes.iter().enumerate() {
        for i in 0..D {
            for j in 0..D {
                h[i][j] += u[n * D + i] * grads[a][j];
            }
        }
    }
    // σ = P Fᵀ / det F.
    let p = law.stress(&h);
    let f = plus_identity(&h);
    let (det, _) = crate::fem::element::invert(&f);
    let mut sigma = [[0.0; 3]; 3];
    for i in 0..D {
        for j in 0..D {
            sigma[i][j] = (0..D).map(|k| p[i][k] * f[j][k]).sum::<f64>() / det;
        }
    }
    sigma
}

/// Measure (length or area) and unit normal of face `f`, out of cell `c`.
fn face_normal(mesh: &Mesh, f: usize, c: usize) -> (f64, [f64; 3]) {
    let d = mesh.dim;
    let p: Vec<[f64; 3]> = mesh
        .face(f)
        .iter()
        .map(|&n| {
            let mut q = [0.0; 3];
            q[..d].copy_from_slice(mesh.node(n));
            q
        })
        .collect();
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let mut n = if d == 2 {
        let t = sub(p[1], p[0]);
        [t[1], -t[0], 0.0]
    } else {
        // Half the cross product of the diagonals: the area vector of a planar quadrilateral.
        let (a, b) = (sub(p[2], p[0]), sub(p[3], p[1]));
        [
            0.5 * (a[1] * b[2] - a[2] * b[1]),
            0.5 * (a[2] * b[0] - a[0] * b[2]),
            0.5 * (a[0] * b[1] - a[1] * b[0]),
        ]
    };
    let measure = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    // Outward: away from the cell's centroid.
    let centroid = |pts: &mut dyn Iterator<Item = [f64; 3]>, k: f64| {
        pts.fold([0.0; 3], |s, q| [s[0] + q[0] / k, s[1] + q[1] / k, s[2] + q[2] / k])
    };
    let fc = centroid(&mut p.iter().copied(), p.len() as f64);
    let cc = centroid(
        &mut mesh.cell(c).iter().map(|&m| {
            let mut q = [0.0; 3];
            q[..d].copy_from_slice(mesh.node(m));
            q
        }),
        nodes_per_cell(d) as f64,
    );
    let out = sub(fc, cc);
    let sign = if n[0] * out[0] + n[1] * out[1] + n[2] * out[2] >= 0.0 {
        1.0
    } else {
        -1.0
    };
    n.iter_mut().for_each(|v| *v *= sign / measure);
    (measure, n)
}
