//! What the particle filters (ball model and MCL) share: resampling and reweighting,
//! the robust likelihood, summaries (modes, mean shift, covariance), entropy, and the
//! SIMD lane helpers the fast kernels are built from.

pub(crate) mod entropy;
pub(crate) mod kld;
pub(crate) mod lanes;
pub(crate) mod likelihood;
pub(crate) mod resampling;
pub(crate) mod summary;

use rand::{Rng, RngCore};
use rand_distr::{Distribution, StandardNormal};

/// One standard normal draw, where its exact shape matters (particles drawn from a
/// relation's Gaussian, reset candidates).
#[inline]
pub(crate) fn gauss(rng: &mut impl Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// 1 / the standard deviation of the sum of four independent uniforms on
/// {0, …, 65535}: √(12 / (4 · (65536² − 1))).
const QUARTERS_SCALE: f64 = 2.642_899_792_130_301_8e-5;

/// Mean of that sum, 4 · 65535 / 2.
const QUARTERS_MEAN: f64 = 131_070.0;

/// Process noise of zero mean and unit variance from one 64-bit word: the sum of its
/// four 16-bit quarters (Irwin–Hall with n = 4, density within 0.015 of the normal's,
/// bounded at ±2√3 ≈ 3.46). The filters' random walk and roughening add it to every
/// particle every update, thousands of draws per frame; this is one word and a few
/// integer operations against the ziggurat's word, table lookups and branch, and a
/// sum of many such steps is normal anyway.
#[inline(always)]
pub(crate) fn process_noise(rng: &mut impl RngCore) -> f64 {
    let w = rng.next_u64();
    let quarters = (w & 0xffff) + ((w >> 16) & 0xffff) + ((w >> 32) & 0xffff) + (w >> 48);
    (quarters as f64 - QUARTERS_MEAN) * QUARTERS_SCALE
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::SmallRng;

    /// The process noise has the normal's first four moments to within its sampling
    /// error (kurtosis 3 − 0.3: Irwin–Hall's with four terms), its bounds, and
    /// the normal's share within 1σ and 2σ to within 0.02 (0.669 and 0.957
    /// against 0.683 and 0.954).
    #[test]
    fn process_noise_is_close_to_a_standard_normal() {
        let mut rng = SmallRng::seed_from_u64(5);
        let n = 400_000;
        let draws: Vec<f64> = (0..n).map(|_| process_noise(&mut rng)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n as f64;
        let skew = draws.iter().map(|d| (d - mean).powi(3)).sum::<f64>() / n as f64;
        let kurt = draws.iter().map(|d| (d - mean).powi(4)).sum::<f64>() / n as f64 / (var * var);
        assert!(mean.abs() < 0.005, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        assert!(skew.abs() < 0.01, "skewness {skew}");
        assert!((kurt - 2.7).abs() < 0.03, "kurtosis {kurt}");
        let bound = 2.0 * 3f64.sqrt();
        assert!(draws.iter().all(|d| d.abs() <= bound + 1e-9));
        let share = |k: f64| draws.iter().filter(|d| d.abs() <= k).count() as f64 / n as f64;
        // Standard normal: 0.6827 within 1σ, 0.9545 within 2σ.
        assert!(
            (share(1.0) - 0.6827).abs() < 0.02,
            "within 1σ {}",
            share(1.0)
        );
        assert!(
            (share(2.0) - 0.9545).abs() < 0.02,
            "within 2σ {}",
            share(2.0)
        );
    }
}
