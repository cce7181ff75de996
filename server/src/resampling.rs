//! Systematic (low-variance) resampling, shared by the particle filters.

use rand::Rng;

/// Indices of `n` draws from `weights` (not necessarily normalized) with one random
/// offset: each particle is kept ⌊n·w⌋ or ⌈n·w⌉ times.
pub fn systematic(weights: &[f64], n: usize, rng: &mut impl Rng, out: &mut Vec<usize>) {
    out.clear();
    let total: f64 = weights.iter().sum();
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

/// Effective sample size 1 / Σ w² of normalized weights.
pub fn effective_sample_size(weights: &[f64]) -> f64 {
    let total: f64 = weights.iter().sum();
    if total <= 0.0 {
        return 0.0;
    }
    1.0 / weights.iter().map(|w| (w / total).powi(2)).sum::<f64>()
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
}
