//! Anderson acceleration of a fixed-point iteration x ← x + f(x), here the
//! kept-Jacobian (chord) Newton iteration of the monolithic FSI, where
//! f(x) = −P⁻¹R(x) with P the kept, factored Jacobian.
//!
//! Type II, as in Walker & Ni (SIAM J. Numer. Anal. 49, 2011): with the
//! last `depth` differences ΔF_j = f_{j+1} − f_j and ΔX_j = x_{j+1} − x_j,
//! γ = argmin ‖f_k − ΔF γ‖ and the update is f_k − (ΔX + ΔF) γ. On a
//! linear map this is GMRES on the preconditioned system, so it recovers
//! much of what the stale Jacobian loses, for one dot-product reduction per
//! iteration. The vectors are this rank's owned parts; the reductions run
//! over `comm`.

use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::collections::VecDeque;

pub struct Anderson {
    depth: usize,
    dx: VecDeque<Vec<f64>>,
    df: VecDeque<Vec<f64>>,
    /// f and the applied update of the last iteration (waiting for the next f).
    last: Option<(Vec<f64>, Vec<f64>)>,
}

impl Anderson {
    pub fn new(depth: usize) -> Anderson {
        Anderson {
            depth,
            dx: VecDeque::new(),
            df: VecDeque::new(),
            last: None,
        }
    }

    /// Forget the history (the map changed: a new Jacobian, a new step).
    pub fn reset(&mut self) {
        self.dx.clear();
        self.df.clear();
        self.last = None;
    }

    /// The accelerated update for the plain update `f` at the current
    /// iterate; report the update actually applied with [`Anderson::applied`].
    pub fn update(&mut self, comm: &SimpleCommunicator, f: &[f64]) -> Vec<f64> {
        if let Some((last_f, last_dx)) = self.last.take() {
            self.df.push_back(f.iter().zip(&last_f).map(|(a, b)| a - b).collect());
            self.dx.push_back(last_dx);
            if self.df.len() > self.depth {
                self.df.pop_front();
                self.dx.pop_front();
            }
        }
        let m = self.df.len();
        let mut step = f.to_vec();
        if m == 0 || self.depth == 0 {
            return step;
        }
        // Normal equations ΔFᵀΔF γ = ΔFᵀ f, reduced over the ranks at once.
        let mut local = vec![0.0; m * m + m];
        for i in 0..m {
            for j in 0..=i {
                local[i * m + j] = dot(&self.df[i], &self.df[j]);
            }
            local[m * m + i] = dot(&self.df[i], f);
        }
        let mut global = vec![0.0; local.len()];
        comm.all_reduce_into(&local[..], &mut global[..], SystemOperation::sum());
        let mut g = vec![0.0; m * m];
        for i in 0..m {
            for j in 0..=i {
                g[i * m + j] = global[i * m + j];
                g[j * m + i] = global[i * m + j];
            }
        }
        let b = global[m * m..].to_vec();
        let Some(gamma) = solve_regularised(&mut g, b, m) else {
            // A degenerate history: start again from the plain update.
            self.reset();
            return step;
        };
        for j in 0..m {
            for (s, (x, y)) in step.iter_mut().zip(self.dx[j].iter().zip(&self.df[j])) {
                *s -= gamma[j] * (x + y);
            }
        }
        step
    }

    /// The update applied after [`Anderson::update`] (it may have been
    /// shortened), with the plain update `f` it was computed from.
    pub fn applied(&mut self, f: Vec<f64>, dx: Vec<f64>) {
        self.last = Some((f, dx));
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solve the small SPD system G γ = b by Cholesky, with a relative
/// Tikhonov shift for near-dependent columns; None if it still fails.
fn solve_regularised(g: &mut [f64], mut b: Vec<f64>, m: usize) -> Option<Vec<f64>> {
    let trace: f64 = (0..m).map(|i| g[i * m + i]).sum();
    if !(trace > 0.0 && trace.is_finite()) {
        return None;
    }
    for i in 0..m {
        g[i * m + i] += 1e-12 * trace;
    }
    // G = L Lᵀ in the lower triangle.
    for j in 0..m {
        let mut d = g[j * m + j];
        for k in 0..j {
            d -= g[j * m + k] * g[j * m + k];
        }
        if d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        g[j * m + j] = d;
        for i in j + 1..m {
            let mut v = g[i * m + j];
            for k in 0..j {
                v -= g[i * m + k] * g[j * m + k];
            }
            g[i * m + j] = v / d;
        }
    }
    for i in 0..m {
        for k in 0..i {
            b[i] -= g[i * m + k] * b[k];
        }
        b[i] /= g[i * m + i];
    }
    for i in (0..m).rev() {
        for k in i + 1..m {
            b[i] -= g[k * m + i] * b[k];
        }
        b[i] /= g[i * m + i];
    }
    Some(b)
}

#[cfg(test)]
mod tests {
    use super::solve_regularised;

    #[test]
    fn cholesky_solves_a_small_spd_system() {
        // G = [[4, 2], [2, 3]], b = G [1, -2] = [0, -4].
        let mut g = vec![4.0, 2.0, 2.0, 3.0];
        let x = solve_regularised(&mut g, vec![0.0, -4.0], 2).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-10 && (x[1] + 2.0).abs() < 1e-10, "{x:?}");
    }
}
