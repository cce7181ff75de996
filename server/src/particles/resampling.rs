//! Systematic (low-variance) resampling, shared by the particle filters.

use crate::particles::lanes;
use rand::Rng;

/// Copies of a particle `systematic` writes without a branch (more take a loop).
const COPIES_WRITTEN: usize = 4;

/// Indices of `n` draws from `weights` (not necessarily normalized, not negative)
/// with one random offset u₀: the draws are u₀ + j·step, and particle i is picked
/// for those in (C_{i−1}, C_i] of the cumulative weights, so it is kept ⌊n·w⌋ or
/// ⌈n·w⌉ times. Its copies are counted from C_i (no data-dependent branch per draw:
/// the walk over the draws mispredicted most of its steps) and written
/// `COPIES_WRITTEN` at a time; the surplus is overwritten by the next particle's.
pub fn systematic(weights: &[f64], n: usize, rng: &mut impl Rng, out: &mut Vec<usize>) {
    out.clear();
    let total = lanes::sum(weights);
    if weights.is_empty() || total <= 0.0 || !total.is_finite() {
        out.extend((0..n).map(|i| i % weights.len().max(1)));
        return;
    }
    let u0 = rng.random::<f64>() * (total / n as f64);
    let per_weight = n as f64 / total;
    out.resize(n + COPIES_WRITTEN, 0);
    let last = weights.len() - 1;
    let (mut cumulative, mut start) = (0.0, 0);
    for (i, &w) in weights[..last].iter().enumerate() {
        cumulative += w;
        // Draws at or below C_i: ⌊(C_i − u₀) / step⌋ + 1, within [start, n] (the
        // cast truncates, which is ⌊·⌋ for x ≥ 0; `floor` is a library call on the
        // baseline x86-64).
        let x = (cumulative - u0) * per_weight;
        let end = if x >= 0.0 {
            (x as usize).saturating_add(1).min(n)
        } else {
            0
        };
        let end = end.max(start);
        out[start..start + COPIES_WRITTEN].fill(i);
        if end - start > COPIES_WRITTEN {
            out[start + COPIES_WRITTEN..end].fill(i);
        }
        start = end;
    }
    // The last particle takes the rest (rounding may leave C_last a hair below).
    out[start..n].fill(last);
    out.truncate(n);
}

/// Reorders `values` by `picks` (the output of `systematic`), with `scratch` as working
/// space. Copied back, not swapped in: `scratch` comes from a pool all filters of a
/// thread share (`particles::scratch`), and a swap would grow a robot's buffers to a
/// ball's.
pub fn gather(values: &mut Vec<f64>, picks: &[usize], scratch: &mut Vec<f64>) {
    scratch.clear();
    scratch.extend(picks.iter().map(|&j| values[j]));
    values.clear();
    values.extend_from_slice(scratch);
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
    let inv_per = 1.0 / measurements.max(1) as f64;
    let (sum_likelihood, total) = scale_by_likelihoods(ws, log_w, max, inv_per);
    if total > 0.0 && total.is_finite() {
        let inv = 1.0 / total;
        ws.iter_mut().for_each(|w| *w *= inv);
    } else {
        ws.iter_mut().for_each(|w| *w = 1.0 / n as f64);
    }
    sum_likelihood / n.max(1) as f64
}

/// `reweight`'s pass: multiplies each weight by its ratio to the best likelihood,
/// exp(lw − `max`) (0 below e^−60), and returns the sums of the per-measurement
/// likelihoods exp(lw · `inv_per`) and of the new weights. Both exps in f32
/// (`lanes::exp_f32`: 3e-7 relative is nothing to a particle weight), the sums in
/// independent lanes, multiversioned so it runs on the widest vectors.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn scale_by_likelihoods(ws: &mut [f64], log_w: &[f64], max: f64, inv_per: f64) -> (f64, f64) {
    const W: usize = lanes::VECTOR_WIDTH;
    let n = ws.len().min(log_w.len());
    let mut likelihood = [0.0; W];
    let mut total = [0.0; W];
    let mut scale = |k: usize, w: &mut f64, lw: f64| {
        likelihood[k] += f64::from(lanes::exp_f32((lw * inv_per) as f32));
        // NaN (a −∞ best) falls below the cut too.
        let d = lw - max;
        let keep = d > NEGLIGIBLE_LOG_RATIO;
        let ratio = f64::from(lanes::exp_f32(if keep { d as f32 } else { 0.0 }));
        *w *= if keep { ratio } else { 0.0 };
        total[k] += *w;
    };
    let whole = n - n % W;
    for (w8, lw8) in ws[..whole]
        .chunks_exact_mut(W)
        .zip(log_w[..whole].chunks_exact(W))
    {
        for k in 0..W {
            scale(k, &mut w8[k], lw8[k]);
        }
    }
    for (w, &lw) in ws[whole..n].iter_mut().zip(&log_w[whole..n]) {
        scale(0, w, lw);
    }
    (likelihood.iter().sum(), total.iter().sum())
}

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

    /// On random weights (zeros and a few heavy particles among them), every draw
    /// count matches the definition: particle i is picked once for each u₀ + j·step
    /// in (C_{i−1}, C_i], counted here independently by walking the draws.
    #[test]
    fn picks_are_the_draws_within_each_cumulative_interval() {
        let mut rng = StdRng::seed_from_u64(11);
        let mut out = Vec::new();
        for trial in 0..300 {
            let len = 1 + trial % 97;
            let n = 1 + (trial * 7) % 130;
            let w: Vec<f64> = (0..len)
                .map(|k| match (k + trial) % 9 {
                    0 => 0.0,
                    1 => 20.0 * rng.random::<f64>(),
                    _ => rng.random::<f64>(),
                })
                .collect();
            let total = lanes::sum(&w);
            if total == 0.0 {
                continue;
            }
            let mut replay = rng.clone();
            systematic(&w, n, &mut rng, &mut out);
            let step = total / n as f64;
            let u0 = replay.random::<f64>() * step;
            assert_eq!(out.len(), n);
            assert!(out.windows(2).all(|p| p[0] <= p[1]), "ordered");
            let mut cumulative = 0.0;
            for (i, &wi) in w.iter().enumerate() {
                let below = cumulative;
                cumulative += wi;
                let copies = out.iter().filter(|&&j| j == i).count();
                if wi == 0.0 {
                    assert_eq!(copies, 0, "trial {trial}: zero weight {i} picked");
                    continue;
                }
                let expected = (0..n)
                    .map(|j| u0 + j as f64 * step)
                    .filter(|&u| u > below && (u <= cumulative || i == len - 1))
                    .count();
                // Rounding of C_i against a draw may move one copy to a neighbour.
                assert!(
                    copies.abs_diff(expected) <= 1,
                    "trial {trial}, particle {i}: {copies} copies, {expected} draws"
                );
            }
        }
    }

    #[test]
    fn gather_reorders_in_the_values_own_buffer() {
        let mut values: Vec<f64> = (0..300).map(f64::from).collect();
        let own = values.as_ptr();
        // Working space as a pool lends it: another filter's, larger.
        let mut scratch = vec![7.0; 1000];
        let picks: Vec<usize> = (0..300).map(|k| (k * 7) % 300).collect();
        gather(&mut values, &picks, &mut scratch);
        assert_eq!(values.as_ptr(), own);
        assert_eq!(values.capacity(), 300);
        for (v, &j) in values.iter().zip(&picks) {
            assert_eq!(*v, j as f64);
        }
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
        // twenty measurements: the ratios to the best hold (to f32's exp, 1e-7).
        for (log_w, m) in [
            ([-1000.0, -1010.0, -1100.0], 1),
            ([-3.0, -13.0, -103.0], 20),
        ] {
            let mut ws = vec![1.0 / 3.0; 3];
            reweight(&mut ws, &log_w, m);
            assert!((ws[0] / ws[1] / 10f64.exp() - 1.0).abs() < 1e-6, "{ws:?}");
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
