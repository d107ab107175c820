//! Gauss–Legendre rules on [-1, 1]^d.

/// Points and weights of the n-point Gauss–Legendre rule on [-1, 1].
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    match n {
        1 => (vec![0.0], vec![2.0]),
        2 => {
            let a = 1.0 / 3f64.sqrt();
            (vec![-a, a], vec![1.0, 1.0])
        }
        3 => {
            let a = (0.6f64).sqrt();
            (vec![-a, 0.0, a], vec![5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])
        }
        4 => {
            let s = (6.0f64 / 5.0).sqrt();
            let a = ((3.0 - 2.0 * s) / 7.0).sqrt();
            let b = ((3.0 + 2.0 * s) / 7.0).sqrt();
            let wa = (18.0 + 30f64.sqrt()) / 36.0;
            let wb = (18.0 - 30f64.sqrt()) / 36.0;
            (vec![-b, -a, a, b], vec![wb, wa, wa, wb])
        }
        _ => panic!("Gauss rule with {n} points not tabulated (1-4)"),
    }
}

/// Tensor-product rule of `n` points per direction on [-1, 1]^dim.
#[derive(Debug, Clone)]
pub struct TensorRule {
    /// Dimension of the reference cell (coordinates per point).
    pub dim: usize,
    /// `n^dim × dim`, point-major; the first direction varies fastest.
    pub points: Vec<f64>,
    /// One per point: the product of the 1D weights.
    pub weights: Vec<f64>,
}

impl TensorRule {
    pub fn new(dim: usize, n: usize) -> TensorRule {
        let (x, w) = gauss_legendre(n);
        Self::tensor(dim, &x, &w)
    }

    /// The vertex rule (2-point Gauss–Lobatto: ξ = ±1, weights 1): the
    /// points are the cell's corners, so an energy integrated with it sees
    /// every corner Jacobian.
    pub fn vertices(dim: usize) -> TensorRule {
        Self::tensor(dim, &[-1.0, 1.0], &[1.0, 1.0])
    }

    fn tensor(dim: usize, x: &[f64], w: &[f64]) -> TensorRule {
        let n = x.len();
        let total = n.pow(dim as u32);
        let mut points = Vec::with_capacity(total * dim);
        let mut weights = Vec::with_capacity(total);
        for q in 0..total {
            let mut rest = q;
            let mut wq = 1.0;
            for _ in 0..dim {
                let i = rest % n;
                rest /= n;
                points.push(x[i]);
                wq *= w[i];
            }
            weights.push(wq);
        }
        TensorRule { dim, points, weights }
    }
    pub fn len(&self) -> usize {
        self.weights.len()
    }
    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }
    pub fn point(&self, q: usize) -> &[f64] {
        &self.points[q * self.dim..(q + 1) * self.dim]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn vertex_rule_integrates_multilinear_functions() {
        for dim in 1..=3 {
            let r = TensorRule::vertices(dim);
            assert_eq!(r.len(), 1 << dim);
            // 1 + ξ_0 + ξ_0 ξ_1 ⋯ ξ_{dim-1} is multilinear; its integral is 2^dim.
            let f = |p: &[f64]| 1.0 + p[0] + p.iter().product::<f64>();
            let got: f64 = (0..r.len()).map(|q| r.weights[q] * f(r.point(q))).sum();
            assert!((got - (1 << dim) as f64).abs() < 1e-14, "dim {dim}: {got}");
            let corners: f64 = (0..r.len())
                .map(|q| r.point(q).iter().map(|x| x.abs()).product::<f64>())
                .sum();
            assert_eq!(corners, r.len() as f64, "every point is a corner");
        }
    }

    #[test]
    fn exact_for_polynomials_up_to_degree_2n_minus_1() {
        for n in 1..=4 {
            let (x, w) = gauss_legendre(n);
            for p in 0..2 * n {
                let q: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(p as i32)).sum();
                let exact = if p % 2 == 1 { 0.0 } else { 2.0 / (p as f64 + 1.0) };
                assert!((q - exact).abs() < 1e-14, "n={n} p={p}");
            }
        }
        let r = TensorRule::new(3, 2);
        assert_eq!(r.len(), 8);
        assert!((r.weights.iter().sum::<f64>() - 8.0).abs() < 1e-14);
    }
}
