//! Substrate consumption kinetics R(Φ) with exact derivatives, and the
//! exact solutions of the batch problem dΦ/dt = −R(Φ) (paper eqs. 16, 23–25).
//!
//! Zero order cannot drive Φ below zero here: it is the Monod law in the
//! limit of a tiny half-saturation `cutoff` (R = k Φ/(Φ + cutoff)), so the
//! rate switches off smoothly at Φ = 0 while it equals k to within
//! `cutoff/Φ` elsewhere.

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kinetics {
    None,
    /// R = k (switched off at Φ = 0 through `cutoff`).
    Zero {
        k: f64,
        cutoff: f64,
    },
    /// R = (k/K) Φ.
    First {
        k: f64,
        half_saturation: f64,
    },
    /// R = k Φ/(K + Φ).
    Monod {
        k: f64,
        half_saturation: f64,
    },
}

impl Kinetics {
    /// Rate R(Φ) (consumption per volume and time).
    #[inline]
    pub fn rate(&self, phi: f64) -> f64 {
        match *self {
            Kinetics::None => 0.0,
            Kinetics::Zero { k, cutoff } => monod(k, cutoff, phi),
            Kinetics::First { k, half_saturation } => k / half_saturation * phi,
            Kinetics::Monod { k, half_saturation } => monod(k, half_saturation, phi),
        }
    }

    /// dR/dΦ.
    #[inline]
    pub fn derivative(&self, phi: f64) -> f64 {
        match *self {
            Kinetics::None => 0.0,
            Kinetics::Zero { k, cutoff } => monod_derivative(k, cutoff, phi),
            Kinetics::First { k, half_saturation } => k / half_saturation,
            Kinetics::Monod { k, half_saturation } => monod_derivative(k, half_saturation, phi),
        }
    }

    /// Zero order is integrated fully implicitly: its rate is constant
    /// while Φ > 0, so nothing is lost, and Φ cannot undershoot zero.
    pub fn implicit_only(&self) -> bool {
        matches!(self, Kinetics::Zero { .. })
    }

    pub fn is_linear(&self) -> bool {
        matches!(self, Kinetics::None | Kinetics::First { .. })
    }

    /// Exact Φ(t) of dΦ/dt = −R(Φ), Φ(0) = φ0 (for Zero: the ideal law
    /// max(φ0 − k t, 0), which the cut-off approximates).
    pub fn batch_exact(&self, phi0: f64, t: f64) -> f64 {
        match *self {
            Kinetics::None => phi0,
            Kinetics::Zero { k, .. } => (phi0 - k * t).max(0.0),
            Kinetics::First { k, half_saturation } => phi0 * (-k * t / half_saturation).exp(),
            Kinetics::Monod { k, half_saturation } => monod_batch(k, half_saturation, phi0, t),
        }
    }
}

/// Below Φ = 0 (undershoots of a steep uptake layer) the rate continues
/// as its tangent (k/K) Φ: rate and derivative stay continuous, so Newton
/// converges quadratically there too, and a negative Φ is pushed back.
#[inline]
fn monod(k: f64, kh: f64, phi: f64) -> f64 {
    if phi < 0.0 {
        return k / kh * phi;
    }
    k * phi / (kh + phi)
}

#[inline]
fn monod_derivative(k: f64, kh: f64, phi: f64) -> f64 {
    let p = phi.max(0.0);
    k * kh / ((kh + p) * (kh + p))
}

/// Solve K ln(Φ/Φ0) + Φ − Φ0 = −k t for Φ by Newton in log Φ (always
/// converges: the left side is increasing and convex in ln Φ).
fn monod_batch(k: f64, kh: f64, phi0: f64, t: f64) -> f64 {
    if t <= 0.0 {
        return phi0;
    }
    let target = -k * t;
    // s = ln(Φ/Φ0); g(s) = K s + Φ0 (e^s − 1) − target.
    let mut s = (target / (kh + phi0)).min(0.0);
    for _ in 0..200 {
        let g = kh * s + phi0 * (s.exp() - 1.0) - target;
        let dg = kh + phi0 * s.exp();
        let step = g / dg;
        s -= step;
        if step.abs() < 1e-15 * (1.0 + s.abs()) {
            break;
        }
    }
    phi0 * s.exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Kinetics; 3] = [
        Kinetics::Zero { k: 1.39, cutoff: 1e-6 },
        Kinetics::First {
            k: 1.39,
            half_saturation: 1.7,
        },
        Kinetics::Monod {
            k: 1.39,
            half_saturation: 1.7,
        },
    ];

    #[test]
    fn derivatives_match_finite_differences() {
        for kin in ALL {
            for phi in [1e-3, 0.1, 1.0, 7.5] {
                let h = 1e-7 * phi;
                let fd = (kin.rate(phi + h) - kin.rate(phi - h)) / (2.0 * h);
                let d = kin.derivative(phi);
                // Scale: |dR/dΦ| or R/Φ, whichever is larger (the zero-order
                // derivative is tiny next to R itself).
                let scale = d.abs().max(kin.rate(phi) / phi);
                assert!((d - fd).abs() <= 1e-6 * scale, "{kin:?} at {phi}: {d} vs {fd}");
            }
        }
    }

    #[test]
    fn exact_batch_solutions_satisfy_the_ode() {
        for kin in ALL {
            let phi0 = 10.0;
            for t in [0.5, 2.0, 5.0] {
                let (h, p) = (1e-5, kin.batch_exact(phi0, t));
                let dpdt = (kin.batch_exact(phi0, t + h) - kin.batch_exact(phi0, t - h)) / (2.0 * h);
                let ideal_rate = match kin {
                    Kinetics::Zero { k, .. } => k,
                    _ => kin.rate(p),
                };
                assert!(
                    (dpdt + ideal_rate).abs() < 1e-6,
                    "{kin:?} t={t}: {dpdt} vs {}",
                    -ideal_rate
                );
            }
        }
        // Monod: the implicit relation holds.
        let (k, kh, phi0, t) = (1.39, 1.7, 10.0, 4.0);
        let p = Kinetics::Monod { k, half_saturation: kh }.batch_exact(phi0, t);
        assert!((kh * (p / phi0).ln() + p - phi0 + k * t).abs() < 1e-12);
    }

    #[test]
    fn zero_order_vanishes_at_zero_and_continues_as_its_tangent_below() {
        let z = Kinetics::Zero { k: 2.0, cutoff: 1e-6 };
        assert_eq!(z.rate(0.0), 0.0);
        assert!((z.rate(1.0) - 2.0).abs() < 3e-6);
        let slope = 2.0 / 1e-6;
        assert!((z.rate(-1e-9) + slope * 1e-9).abs() < 1e-15);
        assert_eq!(z.derivative(-1e-9), slope);
        assert_eq!(z.derivative(0.0), slope);
        let m = Kinetics::Monod {
            k: 3e-2,
            half_saturation: 3e-3,
        };
        // C¹ at 0 (not C²: the difference quotient errs by h R''(0⁺)/4).
        let h = 1e-8;
        assert!(((m.rate(h) - m.rate(-h)) / (2.0 * h) - m.derivative(0.0)).abs() < 1e-4 * m.derivative(0.0));
    }
}
