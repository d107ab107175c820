//! The kept Jacobian turned with the structure.
//!
//! A Jacobian kept over several steps is stale mostly where the flag has
//! turned since it was assembled: its elastic stiffness is that of the old
//! orientation. The structure's laws are objective, so a structure turned
//! rigidly by Q has the stiffness Q K Qᵀ. The kept factorisation is therefore
//! applied in the kept state's frame, J⁻¹ ≈ Q P⁻¹ Qᵀ, with Q the rotation of
//! the structure around each of its nodes (the polar angle of the
//! deformation gradient at the centres of the structure cells around it,
//! averaged). The solution does not change; the iterations that reach it
//! do, and a kept Jacobian lasts longer. 2D only (3D keeps Q = I).

use super::{Fsi, DISPLACEMENT};
use crate::error::Result;
use crate::petsc::Vector;

/// Per owned structure node: the owned index of its first displacement
/// component and the rotation (cos, sin) since the kept Jacobian.
#[derive(Debug, Default, Clone)]
pub(super) struct Corotation {
    pairs: Vec<(usize, f64, f64)>,
}

impl Corotation {
    /// The rotation of the structure from the local state `kept` to `now`.
    pub fn between(fsi: &Fsi, kept: &[f64], now: &[f64]) -> Corotation {
        let mesh = fsi.mesh;
        if mesh.dim != 2 || kept.len() != now.len() {
            return Corotation::default();
        }
        let disp = &fsi.layout.fields[DISPLACEMENT];
        let corners = |nodes: &[usize], u: &[f64]| -> [[f64; 2]; 4] {
            let mut x = [[0.0; 2]; 4];
            for (a, &n) in nodes.iter().enumerate() {
                for i in 0..2 {
                    x[a][i] = mesh.node(n)[i] + u[disp.node_local[n] as usize + i];
                }
            }
            x
        };
        let reference = |nodes: &[usize]| -> [[f64; 2]; 4] {
            let mut x = [[0.0; 2]; 4];
            for (a, &n) in nodes.iter().enumerate() {
                x[a].copy_from_slice(mesh.node(n));
            }
            x
        };
        let (mut sum, mut count) = (vec![0.0; mesh.n_nodes()], vec![0u32; mesh.n_nodes()]);
        // Owned and halo cells, so that an owned node sees all its cells.
        let owned = (0..mesh.n_cells()).map(|c| (mesh.cell(c), mesh.cell_region[c]));
        let halo = (0..mesh.halo_region.len()).map(|c| (mesh.halo_cell(c), mesh.halo_region[c]));
        for (nodes, region) in owned.chain(halo) {
            if fsi.is_fluid[region as usize] {
                continue;
            }
            let x0 = reference(nodes);
            let turn = wrap(polar_angle(&x0, &corners(nodes, now)) - polar_angle(&x0, &corners(nodes, kept)));
            for &n in nodes {
                sum[n] += turn;
                count[n] += 1;
            }
        }
        let start = fsi.layout.rank_start;
        let pairs = (0..mesh.n_owned_nodes)
            .filter(|&n| count[n] > 0 && disp.node_dof[n] >= 0)
            .map(|n| {
                let angle = sum[n] / f64::from(count[n]);
                (disp.node_dof[n] as usize - start, angle.cos(), angle.sin())
            })
            .collect();
        Corotation { pairs }
    }

    /// The largest turn (radians) on this rank.
    pub fn largest_turn(&self) -> f64 {
        self.pairs.iter().map(|p| p.2.atan2(p.1).abs()).fold(0.0, f64::max)
    }

    pub fn is_identity(&self) -> bool {
        self.pairs.is_empty()
    }

    /// v ← Qᵀ v: a residual into the kept Jacobian's frame.
    pub fn turn_to_kept_frame(&self, v: &mut Vector) -> Result<()> {
        self.apply(v, -1.0)
    }

    /// v ← Q v: a solution of the kept Jacobian back into the current frame.
    pub fn turn_to_current_frame(&self, v: &mut Vector) -> Result<()> {
        self.apply(v, 1.0)
    }

    fn apply(&self, v: &mut Vector, sign: f64) -> Result<()> {
        v.write(|v| {
            for &(k, c, s) in &self.pairs {
                let s = sign * s;
                let (a, b) = (v[k], v[k + 1]);
                v[k] = c * a - s * b;
                v[k + 1] = s * a + c * b;
            }
        })?;
        Ok(())
    }
}

/// The angle into (−π, π].
fn wrap(a: f64) -> f64 {
    use std::f64::consts::PI;
    if a > PI {
        a - 2.0 * PI
    } else if a <= -PI {
        a + 2.0 * PI
    } else {
        a
    }
}

/// The rotation angle of the polar decomposition F = R U at the centre of a
/// bilinear quadrilateral (corners in reference order) mapped from `x0` to
/// `x`. At the centre the map's Jacobian is exact from the two diagonals.
fn polar_angle(x0: &[[f64; 2]; 4], x: &[[f64; 2]; 4]) -> f64 {
    let diagonals = |p: &[[f64; 2]; 4]| {
        [
            [p[2][0] - p[0][0], p[1][0] - p[3][0]],
            [p[2][1] - p[0][1], p[1][1] - p[3][1]],
        ]
    };
    let (a, b) = (diagonals(x0), diagonals(x));
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let inv = [[a[1][1] / det, -a[0][1] / det], [-a[1][0] / det, a[0][0] / det]];
    let f = |i: usize, j: usize| b[i][0] * inv[0][j] + b[i][1] * inv[1][j];
    (f(1, 0) - f(0, 1)).atan2(f(0, 0) + f(1, 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> [[f64; 2]; 4] {
        [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]
    }

    fn moved(x0: &[[f64; 2]; 4], f: impl Fn([f64; 2]) -> [f64; 2]) -> [[f64; 2]; 4] {
        let mut x = *x0;
        x.iter_mut().for_each(|p| *p = f(*p));
        x
    }

    #[test]
    fn a_rigid_rotation_is_measured_whatever_the_stretch() {
        let x0 = square();
        for angle in [0.3f64, -1.2, 2.9] {
            let (c, s) = (angle.cos(), angle.sin());
            // Stretch along x and shear, then turn rigidly and translate.
            let x = moved(&x0, |p| {
                let (u, v) = (1.3 * p[0] + 0.0 * p[1], 0.8 * p[1]);
                [c * u - s * v + 5.0, s * u + c * v - 1.0]
            });
            assert!((polar_angle(&x0, &x) - angle).abs() < 1e-12, "{angle}");
        }
        // A symmetric stretch turns nothing.
        let x = moved(&x0, |p| [1.1 * p[0] + 0.2 * p[1], 0.2 * p[0] + 0.9 * p[1]]);
        assert!(polar_angle(&x0, &x).abs() < 1e-12);
    }

    #[test]
    fn angles_wrap_into_one_turn() {
        assert!((wrap(3.5) - (3.5 - 2.0 * std::f64::consts::PI)).abs() < 1e-15);
        assert!((wrap(-3.5) - (2.0 * std::f64::consts::PI - 3.5)).abs() < 1e-15);
        assert_eq!(wrap(0.25), 0.25);
    }
}
