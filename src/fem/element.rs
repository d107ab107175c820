//! Q1 reference elements (bilinear quadrilateral, trilinear hexahedron) and
//! their faces, dimension-generic through const parameters: `D` space
//! dimension, `N = 2^D` nodes.

use super::dual::Scalar;
use super::quadrature::TensorRule;

/// Reference coordinates (±1) of node `a` in Gmsh/VTK order.
fn reference_node(dim: usize, a: usize) -> [f64; 3] {
    const XY: [[f64; 2]; 4] = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
    let mut r = [0.0; 3];
    match dim {
        1 => r[0] = if a == 0 { -1.0 } else { 1.0 },
        2 => r[..2].copy_from_slice(&XY[a]),
        3 => {
            r[..2].copy_from_slice(&XY[a % 4]);
            r[2] = if a < 4 { -1.0 } else { 1.0 };
        }
        _ => unreachable!(),
    }
    r
}

/// Values and reference gradients of the `dim`-dimensional Q1 shape
/// functions (`N = 2^dim`) at the points of `rule`; gradients have `G ≥ dim`
/// slots, the first `dim` used.
fn tabulate<const N: usize, const G: usize>(dim: usize, rule: &TensorRule) -> (Vec<[f64; N]>, Vec<[[f64; G]; N]>) {
    assert_eq!(N, 1 << dim);
    let mut values = Vec::with_capacity(rule.len());
    let mut ref_grads = Vec::with_capacity(rule.len());
    for q in 0..rule.len() {
        let xi = rule.point(q);
        let mut v = [0.0; N];
        let mut g = [[0.0; G]; N];
        for a in 0..N {
            let r = reference_node(dim, a);
            let f: Vec<f64> = (0..dim).map(|j| 0.5 * (1.0 + r[j] * xi[j])).collect();
            v[a] = f.iter().product();
            for j in 0..dim {
                let mut p = 0.5 * r[j];
                for k in 0..dim {
                    if k != j {
                        p *= f[k];
                    }
                }
                g[a][j] = p;
            }
        }
        values.push(v);
        ref_grads.push(g);
    }
    (values, ref_grads)
}

/// `Σ_a values[a] x_a` for node coordinates `x` (`N × dim`, node-major).
#[inline]
fn combine<const N: usize>(values: &[f64; N], x: &[f64], dim: usize) -> [f64; 3] {
    let mut p = [0.0; 3];
    for a in 0..N {
        for i in 0..dim {
            p[i] += values[a] * x[a * dim + i];
        }
    }
    p
}

/// Shape function values and reference gradients tabulated at the points of a rule.
#[derive(Debug, Clone)]
pub struct Q1<const D: usize, const N: usize> {
    /// The rule the functions are tabulated at.
    pub rule: TensorRule,
    /// `values[q][a]`
    pub values: Vec<[f64; N]>,
    /// `ref_grads[q][a][j] = dN_a/dξ_j`
    pub ref_grads: Vec<[[f64; D]; N]>,
}

impl<const D: usize, const N: usize> Q1<D, N> {
    pub fn new(points_per_direction: usize) -> Self {
        Self::with_rule(TensorRule::new(D, points_per_direction))
    }

    /// Tabulated at the cell's corners (`TensorRule::vertices`).
    pub fn at_vertices() -> Self {
        Self::with_rule(TensorRule::vertices(D))
    }

    fn with_rule(rule: TensorRule) -> Self {
        let (values, ref_grads) = tabulate(D, &rule);
        Q1 {
            rule,
            values,
            ref_grads,
        }
    }

    /// Physical gradients and `det J · w` at quadrature point `q` for a cell
    /// with node coordinates `x` (`N × D`, node-major). Returns `det J`
    /// (≤ 0 means the cell is inverted at that point).
    #[inline]
    pub fn gradients<T: Scalar>(&self, q: usize, x: &[T], grads: &mut [[T; D]; N]) -> T {
        let rg = &self.ref_grads[q];
        let mut jac = [[T::from_f64(0.0); D]; D];
        for a in 0..N {
            for i in 0..D {
                let xi = x[a * D + i];
                for j in 0..D {
                    jac[i][j] += xi * rg[a][j];
                }
            }
        }
        let (det, inv) = invert(&jac);
        for a in 0..N {
            for i in 0..D {
                let mut s = T::from_f64(0.0);
                for j in 0..D {
                    s += inv[j][i] * rg[a][j];
                }
                grads[a][i] = s;
            }
        }
        det
    }

    /// Physical position of quadrature point `q`.
    #[inline]
    pub fn position(&self, q: usize, x: &[f64]) -> [f64; 3] {
        combine(&self.values[q], x, D)
    }
}

/// Determinant and inverse of a small matrix (any [`Scalar`], so that
/// automatic differentiation sees through the geometry).
#[inline]
pub fn invert<T: Scalar, const D: usize>(m: &[[T; D]; D]) -> (T, [[T; D]; D]) {
    let mut inv = [[T::from_f64(0.0); D]; D];
    let det;
    match D {
        1 => {
            det = m[0][0];
            inv[0][0] = T::from_f64(1.0) / det;
        }
        2 => {
            det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
            let r = T::from_f64(1.0) / det;
            inv[0][0] = m[1][1] * r;
            inv[0][1] = -m[0][1] * r;
            inv[1][0] = -m[1][0] * r;
            inv[1][1] = m[0][0] * r;
        }
        3 => {
            let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
            let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
            let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
            det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
            let r = T::from_f64(1.0) / det;
            inv[0][0] = c00 * r;
            inv[1][0] = c01 * r;
            inv[2][0] = c02 * r;
            inv[0][1] = (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * r;
            inv[1][1] = (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * r;
            inv[2][1] = (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * r;
            inv[0][2] = (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * r;
            inv[1][2] = (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * r;
            inv[2][2] = (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * r;
        }
        _ => unreachable!(),
    }
    (det, inv)
}

/// A Q1 face (line in 2D, quadrilateral in 3D) embedded in `D` dimensions,
/// `NF = 2^(D-1)` nodes.
#[derive(Debug, Clone)]
pub struct FaceQ1<const D: usize, const NF: usize> {
    /// The rule on the reference face, `D - 1` dimensions.
    pub rule: TensorRule,
    /// `values[q][a]`
    pub values: Vec<[f64; NF]>,
    /// `ref_grads[q][a][j]`, j < D-1 (only the first D-1 entries are used).
    pub ref_grads: Vec<[[f64; 2]; NF]>,
}

impl<const D: usize, const NF: usize> FaceQ1<D, NF> {
    pub fn new(points_per_direction: usize) -> Self {
        let rule = TensorRule::new(D - 1, points_per_direction);
        let (values, ref_grads) = tabulate(D - 1, &rule);
        FaceQ1 {
            rule,
            values,
            ref_grads,
        }
    }

    /// Surface measure (|t0| in 2D, |t0 × t1| in 3D) and the unit normal given
    /// by the node order (orient it with the adjacent cell).
    #[inline]
    pub fn measure_and_normal(&self, q: usize, x: &[f64]) -> (f64, [f64; 3]) {
        let mut t = [[0.0; 3]; 2];
        for a in 0..NF {
            for j in 0..D - 1 {
                for i in 0..D {
                    t[j][i] += x[a * D + i] * self.ref_grads[q][a][j];
                }
            }
        }
        let n = if D == 2 {
            [t[0][1], -t[0][0], 0.0]
        } else {
            [
                t[0][1] * t[1][2] - t[0][2] * t[1][1],
                t[0][2] * t[1][0] - t[0][0] * t[1][2],
                t[0][0] * t[1][1] - t[0][1] * t[1][0],
            ]
        };
        let m = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        (m, [n[0] / m, n[1] / m, n[2] / m])
    }

    /// Physical position of quadrature point `q`.
    #[inline]
    pub fn position(&self, q: usize, x: &[f64]) -> [f64; 3] {
        combine(&self.values[q], x, D)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partition_of_unity_and_linear_reproduction_on_distorted_hex() {
        let e = Q1::<3, 8>::new(2);
        // A distorted hex: unit cube with perturbed nodes.
        let mut x = Vec::new();
        for a in 0..8 {
            let r = reference_node(3, a);
            x.extend([
                0.5 * (r[0] + 1.0) + 0.1 * r[1],
                0.5 * (r[1] + 1.0) + 0.05 * r[2] * r[0],
                0.5 * (r[2] + 1.0),
            ]);
        }
        let mut g = [[0.0; 3]; 8];
        let mut vol = 0.0;
        for q in 0..e.rule.len() {
            let det = e.gradients(q, &x, &mut g);
            assert!(det > 0.0);
            vol += det * e.rule.weights[q];
            let s: f64 = e.values[q].iter().sum();
            assert!((s - 1.0).abs() < 1e-14);
            // Gradient of the linear function f = 2x - y + 3z is reproduced.
            let mut grad = [0.0; 3];
            for a in 0..8 {
                let f = 2.0 * x[3 * a] - x[3 * a + 1] + 3.0 * x[3 * a + 2];
                for i in 0..3 {
                    grad[i] += f * g[a][i];
                }
            }
            assert!((grad[0] - 2.0).abs() < 1e-12 && (grad[1] + 1.0).abs() < 1e-12 && (grad[2] - 3.0).abs() < 1e-12);
        }
        assert!((vol - 1.0).abs() < 1e-12, "volume {vol}");
    }

    #[test]
    fn face_measure_and_normal() {
        let f = FaceQ1::<3, 4>::new(2);
        let x = [0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 2.0, 3.0, 0.0, 0.0, 3.0, 0.0];
        let mut area = 0.0;
        for q in 0..f.rule.len() {
            let (m, n) = f.measure_and_normal(q, &x);
            area += m * f.rule.weights[q];
            assert!((n[2] - 1.0).abs() < 1e-14);
        }
        assert!((area - 6.0).abs() < 1e-12);
        let l = FaceQ1::<2, 2>::new(2);
        let x2 = [0.0, 0.0, 3.0, 4.0];
        let len: f64 = (0..l.rule.len())
            .map(|q| l.measure_and_normal(q, &x2).0 * l.rule.weights[q])
            .sum();
        assert!((len - 5.0).abs() < 1e-12);
    }
}
