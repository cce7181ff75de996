//! Systematic (low-variance) resampling, shared by the particle filters.

use crate::particles::lanes;
use rand::Rng;

/// Indices of `n` draws from `weights` (not necessarily normalized) with one random
/// offset: each particle is kept ⌊n·w⌋ or ⌈n·w⌉ times.
pub fn systematic(weights: &[f64], n: usize, rng: &mut impl Rng, out: &mut Vec<usize>) {
    out.clear();
    let total = lanes::sum(weights);
    if weights.is_empty() || total <= 0.0 || !total.is_finite() {
        out.extend((0..n).map(|i| i % weights.len().max(1)));
        return;
    }
    let step = total / n as f64;
    let mut u = rng.random::<f64>() * step;
    let mut cumulative = weights[0];
    let mut i = 0;
    for _ in 0..n {
        while u > cumulative && i + 1 < weights.len() {
            i += 1;
            cumulative += weights[i];
        }
        out.push(i);
        u += step;
    }
}

/// Reorders `values` by `picks` (the output of `systematic`), reusing `scratch` so a
/// resampling allocates nothing.
pub fn gather(values: &mut Vec<f64>, picks: &[usize], scratch: &mut Vec<f64>) {
    scratch.clear();
    scratch.extend(picks.iter().map(|&j| values[j]));
    std::mem::swap(values, scratch);
}

/// Likelihood ratios below e^this (≈ 1e-26) to the best particle count as zero.
const NEGLIGIBLE_LOG_RATIO: f64 = -60.0;

/// Multiplies normalized weights by the likelihoods exp(`log_w`) and renormalizes
/// (uniform if everything underflowed). Returns the average likelihood per
/// measurement, exp(log_w / `measurements`) averaged over particles, which is
/// comparable across updates with different numbers of measurements.
pub fn reweight(ws: &mut [f64], log_w: &[f64], measurements: usize) -> f64 {
    let n = ws.len();
    let (_, max) = lanes::min_max(log_w);
    let per = measurements.max(1);
    let inv_per = 1.0 / per as f64;
    // exp(lw − max) = exp(lw / per)^per · exp(−max): one exp per particle instead of
    // two, where that stays accurate: few measurements, and every factor that counts
    // (within e^−60 of the best) has its per-measurement likelihood within the range
    // of the f32 exp (above e^−80).
    let scale = (-max).exp();
    let one_exp = per <= MAX_POWER_MEASUREMENTS
        && (max + NEGLIGIBLE_LOG_RATIO) * inv_per >= -80.0
        && scale.is_finite();
    let mut sum_likelihood = 0.0;
    let mut total = 0.0;
    // The per-measurement likelihoods eight at a time in f32 (`wide`'s vector exp:
    // its 1e-7 relative error is nothing to a particle weight).
    for (w8, lw8) in ws
        .chunks_mut(lanes::VECTOR_WIDTH)
        .zip(log_w.chunks(lanes::VECTOR_WIDTH))
    {
        let mut scaled = [0.0f32; lanes::VECTOR_WIDTH];
        for (s, &lw) in scaled.iter_mut().zip(lw8) {
            *s = (lw * inv_per) as f32;
        }
        let likelihoods = lanes::exp8(scaled);
        for ((w, &lw), &l) in w8.iter_mut().zip(lw8).zip(&likelihoods) {
            let per_measurement = f64::from(l);
            sum_likelihood += per_measurement;
            let d = lw - max;
            // Far below the best particle the factor is nil; skipping exp there
            // avoids libm's slow underflow path.
            *w *= if d <= NEGLIGIBLE_LOG_RATIO {
                0.0
            } else if one_exp {
                // Repeated multiplication: `powi` with a run-time exponent is a
                // library call per particle here.
                (1..per).fold(per_measurement, |acc, _| acc * per_measurement) * scale
            } else {
                d.exp()
            };
            total += *w;
        }
    }
    if total > 0.0 && total.is_finite() {
        ws.iter_mut().for_each(|w| *w /= total);
    } else {
        ws.iter_mut().for_each(|w| *w = 1.0 / n as f64);
    }
    sum_likelihood / n.max(1) as f64
}

/// Most measurements per update for which `reweight` raises the per-measurement
/// likelihood to a power rather than calling exp again.
const MAX_POWER_MEASUREMENTS: usize = 8;

/// Short- and long-term averages of the likelihood (w_fast, w_slow) that drive sensor
/// resetting: a filter whose recent likelihood falls below its long-term level has
/// lost track and replaces some particles with samples from the measurements.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LikelihoodAverages {
    fast: f64,
    slow: f64,
    started: bool,
}

impl LikelihoodAverages {
    /// Folds in one update's average likelihood. The first update starts w_slow at no
    /// less than `expected` (a converged filter's level), so a filter that starts lost
    /// resets at once.
    pub fn update(&mut self, w_avg: f64, alpha_fast: f64, alpha_slow: f64, expected: f64) {
        if self.started {
            self.fast += alpha_fast * (w_avg - self.fast);
            self.slow += alpha_slow * (w_avg - self.slow);
        } else {
            self.fast = w_avg;
            self.slow = expected.max(w_avg);
            self.started = true;
        }
    }

    /// Share of particles to replace: 1 − w_fast / (ratio · w_slow), within [0, max].
    pub fn reset_fraction(&self, ratio: f64, max: f64) -> f64 {
        if self.slow > 0.0 {
            (1.0 - self.fast / (ratio * self.slow)).clamp(0.0, max)
        } else {
            0.0
        }
    }

    /// Forgets the history (after a reset of the filter).
    pub fn restart(&mut self) {
        *self = Self::default();
    }
}

/// Effective sample size 1 / Σ w² of normalized weights.
pub fn effective_sample_size(weights: &[f64]) -> f64 {
    let total = lanes::sum(weights);
    if total <= 0.0 {
        return 0.0;
    }
    total * total / lanes::sum_by(weights, |w| w * w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn copies_follow_the_weights_within_one() {
        let w = [0.1, 0.0, 0.6, 0.3];
        let mut rng = StdRng::seed_from_u64(5);
        let mut out = Vec::new();
        for _ in 0..20 {
            systematic(&w, 10, &mut rng, &mut out);
            assert_eq!(out.len(), 10);
            for (i, wi) in w.iter().enumerate() {
                let copies = out.iter().filter(|&&j| j == i).count() as f64;
                assert!((copies - 10.0 * wi).abs() <= 1.0, "{i}: {copies}");
            }
        }
        assert!((effective_sample_size(&[1.0; 4]) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn reweight_normalizes_and_averages_per_measurement() {
        let mut ws = vec![0.25; 4];
        let log_w = [0.0, -2.0, -2.0, -4.0];
        let avg = reweight(&mut ws, &log_w, 2);
        assert!((ws.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // The per-measurement likelihood comes from f32's exp: 1e-7 relative.
        assert!((ws[0] / ws[1] / 2f64.exp() - 1.0).abs() < 1e-6);
        assert!((ws[0] / ws[3] / 4f64.exp() - 1.0).abs() < 1e-6);
        let expected = (1.0 + 2.0 * (-1f64).exp() + (-2f64).exp()) / 4.0;
        assert!((avg - expected).abs() < 1e-6);
    }

    #[test]
    fn reweight_keeps_ratios_far_below_zero_and_with_many_measurements() {
        // A best log-likelihood of −1000 (no single exp of it exists in f64), and
        // twenty measurements: both take the direct exp(lw − max).
        for (log_w, m) in [
            ([-1000.0, -1010.0, -1100.0], 1),
            ([-3.0, -13.0, -103.0], 20),
        ] {
            let mut ws = vec![1.0 / 3.0; 3];
            reweight(&mut ws, &log_w, m);
            assert!((ws[0] / ws[1] / 10f64.exp() - 1.0).abs() < 1e-12, "{ws:?}");
            assert_eq!(ws[2], 0.0, "beyond e^-60 of the best");
        }
    }

    #[test]
    fn a_drop_in_likelihood_asks_for_resets() {
        let mut a = LikelihoodAverages::default();
        a.update(0.1, 0.2, 0.01, 0.5);
        // Started lost: w_slow begins at the expected 0.5.
        assert!((a.reset_fraction(1.0, 1.0) - 0.8).abs() < 1e-12);
        for _ in 0..200 {
            a.update(0.5, 0.2, 0.01, 0.5);
        }
        assert!(a.reset_fraction(0.5, 1.0) == 0.0);
        a.update(0.0, 0.2, 0.01, 0.5);
        a.update(0.0, 0.2, 0.01, 0.5);
        assert!(a.reset_fraction(1.0, 0.3) > 0.0);
    }
}
