//! Nodal Q1 fields carried from one mesh to another covering the same
//! regions (after a remesh): each new node is located in a cell of the old
//! mesh of its own region and the field interpolated there (second order
//! for a smooth field); a conserved quantity is then corrected so that its
//! integral over each region is the old one to round-off.

use super::assembly::region_integrals_of_nodal_field;
use crate::mesh::Mesh;

/// Where each node of the new mesh lies in the old one: a cell and the Q1
/// shape function values there.
pub struct Transfer {
    dim: usize,
    /// Per new node: old cell, and the weights of its nodes.
    at: Vec<(usize, [f64; 8])>,
    /// The largest distance, in reference coordinates, of a new node
    /// outside the old cell it was given (0 when all are inside).
    pub outside: f64,
}

impl Transfer {
    /// Locate every node of `new` in `old` (both whole meshes with the same
    /// region list). A node is looked for in the cells of the regions its
    /// new cells belong to, so that a node inside a region takes that
    /// region's values.
    pub fn new(old: &Mesh, new: &Mesh) -> Transfer {
        let grid = Buckets::new(old);
        let regions = node_regions(new);
        let mut outside: f64 = 0.0;
        let at = (0..new.n_nodes())
            .map(|n| {
                let (c, w, excess) = grid.locate(old, new.node(n), regions[n]);
                outside = outside.max(excess);
                (c, w)
            })
            .collect();
        Transfer {
            dim: old.dim,
            at,
            outside,
        }
    }

    /// The field `values` (`components` per old node, node-major) at the
    /// new nodes.
    pub fn interpolate(&self, old: &Mesh, values: &[f64], components: usize) -> Vec<f64> {
        let npc = crate::mesh::nodes_per_cell(self.dim);
        let mut out = vec![0.0; self.at.len() * components];
        for (n, (c, w)) in self.at.iter().enumerate() {
            for (a, &m) in old.cell(*c).iter().enumerate().take(npc) {
                for k in 0..components {
                    out[n * components + k] += w[a] * values[m * components + k];
                }
            }
        }
        out
    }

    /// `values` interpolated, then scaled on the nodes inside each region
    /// (not on its outline) so that its integral over every region is
    /// that of the old field: a conservative transfer of a concentration.
    /// Returns the field and the largest relative correction.
    pub fn conserve(&self, old: &Mesh, new: &Mesh, values: &[f64]) -> (Vec<f64>, f64) {
        let mut field = self.interpolate(old, values, 1);
        let target = region_integrals_of_nodal_field(old, &old.coords, values);
        let interior = interior_nodes(new);
        let mut largest: f64 = 0.0;
        for (r, &want) in target.iter().enumerate() {
            let inside: Vec<f64> = (0..new.n_nodes())
                .map(|n| if interior[n] == Some(r as u32) { field[n] } else { 0.0 })
                .collect();
            let movable = region_integrals_of_nodal_field(new, &new.coords, &inside)[r];
            let have = region_integrals_of_nodal_field(new, &new.coords, &field)[r];
            if movable.abs() <= f64::MIN_POSITIVE {
                continue;
            }
            let scale = 1.0 + (want - have) / movable;
            largest = largest.max((scale - 1.0).abs());
            for n in 0..new.n_nodes() {
                if interior[n] == Some(r as u32) {
                    field[n] *= scale;
                }
            }
        }
        (field, largest)
    }
}

/// The region of the cells around each node (the first seen).
fn node_regions(mesh: &Mesh) -> Vec<u32> {
    let mut r = vec![u32::MAX; mesh.n_nodes()];
    for c in 0..mesh.n_cells() {
        for &n in mesh.cell(c) {
            if r[n] == u32::MAX {
                r[n] = mesh.cell_region[c];
            }
        }
    }
    r
}

/// Per node, its region when all its cells are of that one region, and
/// it is not on the domain boundary; else `None`.
fn interior_nodes(mesh: &Mesh) -> Vec<Option<u32>> {
    let mut r: Vec<Option<Option<u32>>> = vec![None; mesh.n_nodes()];
    for c in 0..mesh.n_cells() {
        let reg = mesh.cell_region[c];
        for &n in mesh.cell(c) {
            r[n] = match r[n] {
                None => Some(Some(reg)),
                Some(Some(x)) if x == reg => Some(Some(x)),
                _ => Some(None),
            };
        }
    }
    let mut out: Vec<Option<u32>> = r.into_iter().map(Option::flatten).collect();
    for f in 0..mesh.n_faces() {
        for &n in mesh.face(f) {
            out[n] = None;
        }
    }
    out
}

/// Cells of the old mesh sorted into a uniform grid of buckets by their
/// bounding boxes.
struct Buckets {
    dim: usize,
    lo: [f64; 3],
    h: [f64; 3],
    n: [usize; 3],
    cells: Vec<Vec<usize>>,
}

impl Buckets {
    fn new(mesh: &Mesh) -> Buckets {
        let dim = mesh.dim;
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for i in 0..mesh.n_nodes() {
            for (k, &x) in mesh.node(i).iter().enumerate() {
                lo[k] = lo[k].min(x);
                hi[k] = hi[k].max(x);
            }
        }
        // About one cell per bucket.
        let per_axis = (mesh.n_cells() as f64).powf(1.0 / dim as f64).ceil().max(1.0) as usize;
        let mut n = [1; 3];
        let mut h = [1.0; 3];
        for k in 0..dim {
            n[k] = per_axis;
            h[k] = ((hi[k] - lo[k]) / per_axis as f64).max(f64::MIN_POSITIVE);
        }
        let mut b = Buckets {
            dim,
            lo,
            h,
            n,
            cells: vec![Vec::new(); n[0] * n[1] * n[2]],
        };
        for c in 0..mesh.n_cells() {
            let (mut a, mut z) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for &m in mesh.cell(c) {
                for (k, &x) in mesh.node(m).iter().enumerate() {
                    a[k] = a[k].min(x);
                    z[k] = z[k].max(x);
                }
            }
            let (i0, i1) = (b.index(&a), b.index(&z));
            for i in i0[0]..=i1[0] {
                for j in i0[1]..=i1[1] {
                    for k in i0[2]..=i1[2] {
                        b.cells[(k * n[1] + j) * n[0] + i].push(c);
                    }
                }
            }
        }
        b
    }

    fn index(&self, p: &[f64]) -> [usize; 3] {
        let mut ix = [0; 3];
        for k in 0..self.dim {
            let v = ((p[k] - self.lo[k]) / self.h[k]).floor();
            ix[k] = (v.max(0.0) as usize).min(self.n[k] - 1);
        }
        ix
    }

    /// The cell of region `region` containing `p` (or the one it is least
    /// outside of, searching outwards ring by ring), the shape function
    /// values at `p`, and how far outside it lies in reference units.
    fn locate(&self, mesh: &Mesh, p: &[f64], region: u32) -> (usize, [f64; 8], f64) {
        let centre = self.index(p);
        let mut best: Option<(usize, [f64; 8], f64)> = None;
        let rings = self.n.iter().copied().max().unwrap_or(1);
        for ring in 0..=rings {
            for b in self.ring(centre, ring) {
                for &c in &self.cells[b] {
                    if mesh.cell_region[c] != region {
                        continue;
                    }
                    let (w, excess) = shape_at(mesh, c, p);
                    if best.as_ref().map_or(true, |x| excess < x.2) {
                        best = Some((c, w, excess));
                    }
                }
            }
            // A cell that contains the point: no other ring can do better.
            if best.as_ref().is_some_and(|x| x.2 <= 1e-12) {
                break;
            }
            // Past the first ring that found candidates, one more ring covers
            // the cells whose boxes reach into this one.
            if best.is_some() && ring > 0 {
                break;
            }
        }
        best.unwrap_or((0, [0.0; 8], f64::INFINITY))
    }

    /// Bucket indices at Chebyshev distance `ring` from `centre`.
    fn ring(&self, centre: [usize; 3], ring: usize) -> Vec<usize> {
        let r = ring as i64;
        let span = |k: usize| -> Vec<i64> {
            if k >= self.dim {
                return vec![0];
            }
            (centre[k] as i64 - r..=centre[k] as i64 + r)
                .filter(|&i| i >= 0 && i < self.n[k] as i64)
                .collect()
        };
        let (xs, ys, zs) = (span(0), span(1), span(2));
        let mut out = Vec::new();
        for &k in &zs {
            for &j in &ys {
                for &i in &xs {
                    let d = (i - centre[0] as i64)
                        .abs()
                        .max((j - centre[1] as i64).abs())
                        .max((k - centre[2] as i64).abs());
                    if d == r {
                        out.push((k as usize * self.n[1] + j as usize) * self.n[0] + i as usize);
                    }
                }
            }
        }
        out
    }
}

/// Q1 shape function values of cell `c` at physical point `p`, and how far
/// the point lies outside the cell in reference units (`shape_at_corners`).
fn shape_at(mesh: &Mesh, c: usize, p: &[f64]) -> ([f64; 8], f64) {
    let mut corners = [[0.0; 3]; 8];
    for (a, &m) in mesh.cell(c).iter().enumerate().take(1 << mesh.dim) {
        corners[a][..mesh.dim].copy_from_slice(mesh.node(m));
    }
    shape_at_corners(mesh.dim, &corners, p)
}

/// Q1 shape function values at physical point `p` of the cell with
/// `corners` (Newton on the reference coordinates), and how far the
/// reference point lies outside [−1, 1]^dim. Outside a distorted cell the
/// bilinear map may have no inverse, and Newton then stops anywhere,
/// inside the cell as well: such a cell is reported infinitely far, so
/// that the search keeps looking for the cell that does contain `p`.
fn shape_at_corners(dim: usize, corners: &[[f64; 3]; 8], p: &[f64]) -> ([f64; 8], f64) {
    let mut xi = [0.0; 3];
    // The last Newton update: near round-off it stalls at about
    // ε |x| / h (1.8e-14 for a cell of 0.05 at x = 2), far above ε.
    let mut last_step = f64::INFINITY;
    for _ in 0..30 {
        let (n, dn) = q1(dim, &xi);
        // Residual x(ξ) − p and the Jacobian dx/dξ.
        let (mut r, mut j) = ([0.0; 3], [[0.0; 3]; 3]);
        for (a, x) in corners.iter().enumerate().take(1 << dim) {
            for i in 0..dim {
                r[i] += n[a] * x[i];
                for k in 0..dim {
                    j[i][k] += dn[a][k] * x[i];
                }
            }
        }
        for i in 0..dim {
            r[i] -= p[i];
        }
        let Some(step) = solve(dim, &j, &r) else { break };
        let mut size: f64 = 0.0;
        for k in 0..dim {
            xi[k] -= step[k];
            size = size.max(step[k].abs());
            // Far outside: the cell is not the one.
            xi[k] = xi[k].clamp(-10.0, 10.0);
        }
        last_step = size;
        if size < 1e-14 {
            break;
        }
    }
    let excess = if last_step < 1e-10 {
        xi[..dim].iter().map(|&v| (v.abs() - 1.0).max(0.0)).fold(0.0, f64::max)
    } else {
        f64::INFINITY
    };
    let mut w = [0.0; 8];
    // Outside the cell (round-off at the outline): the nearest point of it.
    let mut clamped = xi;
    clamped.iter_mut().for_each(|v| *v = v.clamp(-1.0, 1.0));
    let (n, _) = q1(dim, &clamped);
    w[..1 << dim].copy_from_slice(&n[..1 << dim]);
    (w, excess)
}

/// Q1 values and reference gradients at `xi` (Gmsh node order).
fn q1(dim: usize, xi: &[f64; 3]) -> ([f64; 8], [[f64; 3]; 8]) {
    const SIGNS: [[f64; 3]; 8] = [
        [-1.0, -1.0, -1.0],
        [1.0, -1.0, -1.0],
        [1.0, 1.0, -1.0],
        [-1.0, 1.0, -1.0],
        [-1.0, -1.0, 1.0],
        [1.0, -1.0, 1.0],
        [1.0, 1.0, 1.0],
        [-1.0, 1.0, 1.0],
    ];
    let (mut n, mut dn) = ([0.0; 8], [[0.0; 3]; 8]);
    for a in 0..1 << dim {
        let f: Vec<f64> = (0..dim).map(|k| 0.5 * (1.0 + SIGNS[a][k] * xi[k])).collect();
        n[a] = f.iter().product();
        for k in 0..dim {
            dn[a][k] = 0.5 * SIGNS[a][k] * (0..dim).filter(|&m| m != k).map(|m| f[m]).product::<f64>();
        }
    }
    (n, dn)
}

/// `J⁻¹ r` for a 2×2 or 3×3 `J`; `None` when singular.
fn solve(dim: usize, j: &[[f64; 3]; 3], r: &[f64; 3]) -> Option<[f64; 3]> {
    let mut m = [[0.0; 3]; 3];
    for i in 0..dim {
        m[i][..dim].copy_from_slice(&j[i][..dim]);
    }
    if dim == 2 {
        let (det, inv) = super::element::invert::<f64, 2>(&[[m[0][0], m[0][1]], [m[1][0], m[1][1]]]);
        if !det.is_finite() || det == 0.0 {
            return None;
        }
        return Some([
            inv[0][0] * r[0] + inv[0][1] * r[1],
            inv[1][0] * r[0] + inv[1][1] * r[1],
            0.0,
        ]);
    }
    let (det, inv) = super::element::invert::<f64, 3>(&m);
    if !det.is_finite() || det == 0.0 {
        return None;
    }
    let mut x = [0.0; 3];
    for i in 0..3 {
        x[i] = (0..3).map(|k| inv[i][k] * r[k]).sum();
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};

    fn channel(nx: usize, ny: usize, shear: f64) -> Mesh {
        let mut m = build(&BlockSpec {
            axes: vec![Axis::uniform(0.0, 2.0, nx), Axis::uniform(0.0, 1.0, ny)],
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion::new("biofilm", vec![0.0, 0.0], vec![2.0, 0.4])],
            holes: Vec::new(),
            interface_name: "interface".into(),
        });
        // Bend the inner lines, not the outline: a mesh unlike the other's.
        for i in 0..m.n_nodes() {
            let (x, y) = (m.coords[2 * i], m.coords[2 * i + 1]);
            m.coords[2 * i] += shear * (std::f64::consts::PI * x / 2.0).sin() * y * (1.0 - y) * (y - 0.4).powi(2);
        }
        m
    }

    fn smooth(p: &[f64]) -> f64 {
        (1.3 * p[0]).sin() * (2.1 * p[1]).cos() + p[0] * p[1]
    }

    #[test]
    fn a_smooth_field_is_carried_over_at_second_order() {
        let mut errors = Vec::new();
        for k in 0..3 {
            let (old, new) = (channel(10 << k, 5 << k, 0.3), channel(15 << k, 10 << k, -0.2));
            let values: Vec<f64> = (0..old.n_nodes()).map(|n| smooth(old.node(n))).collect();
            let t = Transfer::new(&old, &new);
            assert!(t.outside <= 1e-9, "every new node inside an old cell: {}", t.outside);
            let got = t.interpolate(&old, &values, 1);
            let err = (0..new.n_nodes())
                .map(|n| (got[n] - smooth(new.node(n))).abs())
                .fold(0.0, f64::max);
            errors.push(err);
        }
        let orders: Vec<f64> = errors.windows(2).map(|e| (e[0] / e[1]).log2()).collect();
        eprintln!("transfer errors {errors:?}, observed orders {orders:?}");
        assert!(orders.iter().all(|&p| p > 1.8), "errors {errors:?}, orders {orders:?}");
    }

    /// A point below a skewed cell (taken from a remeshed finger), where
    /// Newton on the bilinear map does not converge: the cell is not
    /// reported as containing it.
    #[test]
    fn a_point_outside_a_distorted_cell_is_not_placed_inside_it() {
        let corners = [
            [2.243038377705208e-4, 8.997756639858676e-5, 0.0],
            [2.2843922979888024e-4, 8.239123256255941e-5, 0.0],
            [2.3439899278769713e-4, 8.115792062388424e-5, 0.0],
            [2.3202935072441893e-4, 8.972939218888505e-5, 0.0],
        ];
        let mut all = [[0.0; 3]; 8];
        all[..4].copy_from_slice(&corners);
        let p = [2.244951417833224e-4, 7.788352276367967e-5];
        let (w, excess) = shape_at_corners(2, &all, &p);
        let at: Vec<f64> = (0..2).map(|i| (0..4).map(|a| w[a] * corners[a][i]).sum()).collect();
        eprintln!("weights {:?}, excess {excess:e}, interpolated point {at:?}", &w[..4]);
        // p lies below every corner: whatever the weights, it is outside.
        assert!(excess > 0.1, "a point outside the cell reported at excess {excess}");
        // A point inside is found with its weights.
        let centre = [
            0.25 * corners.iter().map(|c| c[0]).sum::<f64>(),
            0.25 * corners.iter().map(|c| c[1]).sum::<f64>(),
        ];
        let (w, excess) = shape_at_corners(2, &all, &centre);
        let at: Vec<f64> = (0..2).map(|i| (0..4).map(|a| w[a] * corners[a][i]).sum()).collect();
        assert!(excess == 0.0 && (at[0] - centre[0]).abs() < 1e-18 && (at[1] - centre[1]).abs() < 1e-18);
    }

    #[test]
    fn a_concentration_keeps_its_mass_in_every_region() {
        let (old, new) = (channel(12, 5, 0.3), channel(17, 10, -0.2));
        let values: Vec<f64> = (0..old.n_nodes()).map(|n| 1.0 + smooth(old.node(n)).powi(2)).collect();
        let t = Transfer::new(&old, &new);
        let (got, correction) = t.conserve(&old, &new, &values);
        eprintln!("largest mass correction {correction:.3e}");
        let before = region_integrals_of_nodal_field(&old, &old.coords, &values);
        let after = region_integrals_of_nodal_field(&new, &new.coords, &got);
        for (b, a) in before.iter().zip(&after) {
            assert!((a - b).abs() <= 1e-13 * b.abs(), "{b} -> {a}");
        }
        // A correction of the interpolation error's size, not more.
        assert!(correction > 0.0 && correction < 1e-2, "{correction}");
        // Without the correction the mass is not kept: the test can fail.
        let plain = region_integrals_of_nodal_field(&new, &new.coords, &t.interpolate(&old, &values, 1));
        assert!((plain[0] - before[0]).abs() > 1e-8 * before[0].abs());
    }
}
