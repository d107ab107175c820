//! Periodic steady states of a monitored signal: mean, amplitude and
//! frequency over its last complete periods, and whether it has settled.

/// What the last periods of a signal look like.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Periodic {
    /// The time average over the periods used.
    pub mean: f64,
    /// Half the peak-to-peak range, averaged over the periods used.
    pub amplitude: f64,
    /// The last period's (max + min)/2 and (max - min)/2: the mean and
    /// amplitude as the Turek–Hron benchmark defines them.
    pub last_mid: f64,
    pub last_half_range: f64,
    pub frequency: f64,
    /// Periods used.
    pub periods: usize,
    /// Largest relative change of period and amplitude between the periods used.
    pub variation: f64,
    /// Samples `window.0..window.1` span the periods used (for averaging
    /// other quantities recorded with the signal over the same periods).
    pub window: (usize, usize),
}

impl Periodic {
    /// A real oscillation (not round-off around a steady value) whose
    /// periods and amplitudes agree to `tolerance`.
    pub fn is_settled(&self, tolerance: f64) -> bool {
        self.amplitude > 1e-8 * self.mean.abs().max(1e-300) && self.variation <= tolerance
    }
}

/// Fewest samples a period must span to count (resolved in time).
const MIN_SAMPLES_PER_PERIOD: usize = 8;

/// Analyse the last `periods` complete periods of `(t, y)` (uniform or not),
/// cut at upward crossings of the signal's mean over the window. `None` if
/// fewer periods are there.
pub fn analyse(t: &[f64], y: &[f64], periods: usize) -> Option<Periodic> {
    let n = t.len();
    if n < 4 || periods == 0 {
        return None;
    }
    // Mean over the second half, then upward crossings of it.
    let half = n / 2;
    let level = y[half..].iter().sum::<f64>() / (n - half) as f64;
    // A crossing counts only after the signal has been below the level by
    // a tenth of its half range since the last one: ripples riding on the
    // oscillation (a transient, a higher harmonic) cross the mean too.
    let (lo, hi) = y[half..]
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let band = 0.05 * (hi - lo);
    let mut armed = false;
    let mut crossings = Vec::new();
    for k in 1..n {
        armed |= y[k - 1] < level - band;
        if armed && y[k - 1] < level && y[k] >= level {
            // Linear interpolation of the crossing time.
            let s = (level - y[k - 1]) / (y[k] - y[k - 1]);
            crossings.push((k, t[k - 1] + s * (t[k] - t[k - 1])));
            armed = false;
        }
    }
    if crossings.len() < periods + 1 {
        return None;
    }
    let used = &crossings[crossings.len() - periods - 1..];
    // A period of a few samples is the time step's noise, not an oscillation.
    if used.windows(2).any(|w| w[1].0 - w[0].0 < MIN_SAMPLES_PER_PERIOD) {
        return None;
    }
    let mut lengths = Vec::new();
    let mut amplitudes = Vec::new();
    let (mut sum, mut weight) = (0.0, 0.0);
    for w in used.windows(2) {
        let (k0, t0) = w[0];
        let (k1, t1) = w[1];
        lengths.push(t1 - t0);
        let seg = &y[k0..=k1];
        let (lo, hi) = seg
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        amplitudes.push(0.5 * (hi - lo));
        for k in k0..k1 {
            let dt = t[k + 1] - t[k];
            sum += 0.5 * (y[k] + y[k + 1]) * dt;
            weight += dt;
        }
    }
    let spread = |v: &[f64]| {
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        if mean.abs() > 0.0 {
            (hi - lo) / mean.abs()
        } else {
            0.0
        }
    };
    let period = (used[used.len() - 1].1 - used[0].1) / periods as f64;
    let last = &y[used[used.len() - 2].0..=used[used.len() - 1].0];
    let (lo, hi) = last
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    Some(Periodic {
        last_mid: 0.5 * (hi + lo),
        last_half_range: 0.5 * (hi - lo),
        mean: sum / weight,
        amplitude: amplitudes.iter().sum::<f64>() / amplitudes.len() as f64,
        frequency: 1.0 / period,
        periods,
        variation: spread(&lengths).max(spread(&amplitudes)),
        window: (used[0].0, used[used.len() - 1].0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A skewed wave (|sin|-like humps): Turek & Hron's mean, the middle of
    /// the range, is not the time average.
    #[test]
    fn the_benchmark_mean_is_the_middle_of_the_last_periods_range() {
        let t: Vec<f64> = (0..20000).map(|k| k as f64 * 1e-3).collect();
        let w = 2.0 * std::f64::consts::PI * 1.5;
        let y: Vec<f64> = t.iter().map(|&t| (w * t).sin() + 0.4 * (2.0 * w * t).cos()).collect();
        let p = analyse(&t, &y, 3).expect("periodic");
        let (lo, hi) = (0..100000)
            .map(|k| {
                let s = k as f64 / 100000.0 * 2.0 * std::f64::consts::PI;
                s.sin() + 0.4 * (2.0 * s).cos()
            })
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        assert!((p.last_mid - 0.5 * (hi + lo)).abs() < 1e-3, "{p:?}");
        assert!((p.last_half_range - 0.5 * (hi - lo)).abs() < 1e-3, "{p:?}");
        assert!(p.mean.abs() < 1e-3 && (p.last_mid - p.mean).abs() > 0.1, "{p:?}");
    }

    #[test]
    fn a_settled_sine_is_recognised() {
        let (f, mean, amp) = (2.3, 0.7, 1.9);
        let t: Vec<f64> = (0..20000).map(|k| k as f64 * 1e-3).collect();
        // A decaying transient, then the periodic state; plus a harmonic.
        let y: Vec<f64> = t
            .iter()
            .map(|&t| {
                mean + amp * (2.0 * std::f64::consts::PI * f * t).sin()
                    + 0.2 * amp * (4.0 * std::f64::consts::PI * f * t).sin()
                    + 3.0 * (-t).exp()
            })
            .collect();
        let p = analyse(&t, &y, 5).expect("periodic");
        assert!((p.frequency - f).abs() < 1e-3 * f, "{p:?}");
        assert!((p.mean - mean).abs() < 1e-3, "{p:?}");
        // Half peak-to-peak of sin + 0.2 sin(2·): max of the sum.
        let peak = (0..100000)
            .map(|k| {
                let s = k as f64 / 100000.0 * 2.0 * std::f64::consts::PI;
                s.sin() + 0.2 * (2.0 * s).sin()
            })
            .fold(f64::NEG_INFINITY, f64::max);
        assert!((p.amplitude - amp * peak).abs() < 1e-3 * amp, "{p:?}");
        assert!(p.variation < 1e-3, "{p:?}");
        assert!(p.is_settled(1e-2));
        // sin + 0.2 sin(2·) is symmetric in range: (max + min)/2 is the mean
        // and (max - min)/2 the amplitude of the last period too.
        assert!((p.last_mid - mean).abs() < 1e-3 && (p.last_half_range - amp * peak).abs() < 1e-3 * amp);
        // The window spans 5 periods at the end of the signal.
        let span = t[p.window.1] - t[p.window.0];
        assert!(
            (span - 5.0 / f).abs() < 2e-3 && p.window.1 >= t.len() - 1 - (1e3 / f) as usize,
            "{p:?}"
        );
    }

    #[test]
    fn ripples_at_the_mean_do_not_count_as_periods() {
        let f = 2.0;
        let t: Vec<f64> = (0..8000).map(|k| k as f64 * 5e-4).collect();
        // A fast ripple steeper than the oscillation where it crosses its
        // mean: every crossing of the sine comes with several of the sum.
        let y: Vec<f64> = t
            .iter()
            .map(|&t| {
                let w = 2.0 * std::f64::consts::PI * f * t;
                w.sin() + 0.06 * (40.0 * w).sin()
            })
            .collect();
        let p = analyse(&t, &y, 3).expect("periodic");
        assert!((p.frequency - f).abs() < 1e-2 * f, "{p:?}");
        assert!(p.variation < 0.05, "{p:?}");
    }

    #[test]
    fn an_unresolved_oscillation_is_not_periodic() {
        // Five samples per period: a step-to-step ripple.
        let t: Vec<f64> = (0..200).map(|k| k as f64).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&t| (2.0 * std::f64::consts::PI * t / 5.0).sin())
            .collect();
        assert!(analyse(&t, &y, 3).is_none());
    }

    #[test]
    fn too_short_a_signal_is_not_periodic() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 1e-2).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&t| (2.0 * std::f64::consts::PI * 0.3 * t).sin())
            .collect();
        assert!(analyse(&t, &y, 5).is_none());
    }

    #[test]
    fn round_off_around_a_steady_value_is_not_an_oscillation() {
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 1e-2).collect();
        let y: Vec<f64> = (0..1000)
            .map(|k| 3.0 + 1e-15 * ((k * 7919 % 13) as f64 - 6.0))
            .collect();
        if let Some(p) = analyse(&t, &y, 3) {
            assert!(!p.is_settled(0.1), "{p:?}");
        }
    }
}
