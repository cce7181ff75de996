//! The filters' random draws: true normals where their shape matters (`gauss`), the
//! ball's one-word process noise (`process_noise`), and MCL's normals in vector lanes
//! (`LaneRng` + `fill_normals`).

use crate::particles::lanes;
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
/// bounded at ±2√3 ≈ 3.46). The ball model's random walk and roughening add it to
/// every particle every update, thousands of draws per frame; this is one word and a
/// few integer operations against the ziggurat's word, table lookups and branch, and
/// a sum of many such steps is normal anyway. (MCL takes `fill_normals`: with this
/// noise a walking robot's belief ended wider than with true normals.)
#[inline(always)]
pub(crate) fn process_noise(rng: &mut impl RngCore) -> f64 {
    let w = rng.next_u64();
    let quarters = (w & 0xffff) + ((w >> 16) & 0xffff) + ((w >> 32) & 0xffff) + (w >> 48);
    (quarters as f64 - QUARTERS_MEAN) * QUARTERS_SCALE
}

/// Generator lanes of `LaneRng`.
const RNG_LANES: usize = 8;

/// Eight xoshiro128++ generators side by side (Blackman & Vigna), one per vector
/// lane, for the normals of `fill_normals`: eight 32-bit words per step where the
/// scalar generator gives one 64-bit word (its serial state update was half of the
/// noise's cost). Seeded from another generator, each lane its own stream.
#[derive(Debug, Clone)]
pub(crate) struct LaneRng {
    state: [[u32; RNG_LANES]; 4],
}

impl LaneRng {
    pub(crate) fn from_rng(rng: &mut impl RngCore) -> Self {
        let mut state = [[0u32; RNG_LANES]; 4];
        for word in state.iter_mut().flatten() {
            *word = rng.next_u32();
        }
        // A lane's state must not be all zero.
        for lane in 0..RNG_LANES {
            if state.iter().all(|w| w[lane] == 0) {
                state[0][lane] = 1;
            }
        }
        Self { state }
    }

    /// Fills `out` with uniform words; a partial last step discards its surplus.
    pub(crate) fn fill(&mut self, out: &mut [u32]) {
        xoshiro_lanes(&mut self.state, out);
    }
}

/// `LaneRng::fill`'s steps, multiversioned so the lanes run as one vector each.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn xoshiro_lanes(state: &mut [[u32; RNG_LANES]; 4], out: &mut [u32]) {
    let mut s = *state;
    let mut whole = out.chunks_exact_mut(RNG_LANES);
    for chunk in &mut whole {
        let result = xoshiro_step(&mut s);
        for (o, r) in chunk.iter_mut().zip(result) {
            *o = r;
        }
    }
    let rest = whole.into_remainder();
    if !rest.is_empty() {
        let result = xoshiro_step(&mut s);
        rest.copy_from_slice(&result[..rest.len()]);
    }
    *state = s;
}

/// One xoshiro128++ step of every lane.
#[inline(always)]
fn xoshiro_step(s: &mut [[u32; RNG_LANES]; 4]) -> [u32; RNG_LANES] {
    let mut result = [0u32; RNG_LANES];
    for k in 0..RNG_LANES {
        result[k] = s[0][k]
            .wrapping_add(s[3][k])
            .rotate_left(7)
            .wrapping_add(s[0][k]);
        let t = s[1][k] << 9;
        s[2][k] ^= s[0][k];
        s[3][k] ^= s[1][k];
        s[1][k] ^= s[2][k];
        s[0][k] ^= s[3][k];
        s[2][k] ^= t;
        s[3][k] = s[3][k].rotate_left(11);
    }
    result
}

/// Words per `box_muller` call in `fill_normals` (two normals each).
const NORMAL_WORDS: usize = 64;

/// Fills `out` with standard normal draws for MCL's motion noise and roughening (six
/// per particle per frame): Box–Muller, two normals per two 32-bit words of `LaneRng`, in
/// f32 lanes (`box_muller`), against the ziggurat's 64-bit word, table lookups and
/// branch per draw. The draws are normals to f32 rounding (tails cut at 5.8σ, the 24-bit
/// uniform's smallest value), which a particle's noise cannot tell from f64. A
/// partial last block discards its unused draws.
pub(crate) fn fill_normals(rng: &mut LaneRng, out: &mut [f64]) {
    let mut bits = [0u32; 2 * NORMAL_WORDS];
    let mut block = [0.0f32; 2 * NORMAL_WORDS];
    for chunk in out.chunks_mut(2 * NORMAL_WORDS) {
        let used = chunk.len().div_ceil(2);
        let bits = &mut bits[..2 * used];
        rng.fill(bits);
        let (radius_bits, angle_bits) = bits.split_at(used);
        box_muller(radius_bits, angle_bits, &mut block[..2 * used]);
        for (o, &z) in chunk.iter_mut().zip(&block) {
            *o = f64::from(z);
        }
    }
}

/// Box–Muller on the top 24 bits of each word's halves, u₁ from `radius_bits[i]` and
/// u₂ from `angle_bits[i]`: `out[i]` = r cos φ and `out[n + i]` = r sin φ with
/// r = √(−2 ln u₁), φ = 2π u₂ − π. ln and sin/cos are polynomials (`lanes::ln_f32`,
/// `lanes::sin_cos_pi`) and the words 32-bit (eight to a vector), so the loop vectorizes;
/// multiversioned like the filters' kernels.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn box_muller(radius_bits: &[u32], angle_bits: &[u32], out: &mut [f32]) {
    const UNIT: f32 = 1.0 / (1u32 << 24) as f32;
    let n = radius_bits.len().min(angle_bits.len()).min(out.len() / 2);
    let (cosines, sines) = out.split_at_mut(n);
    let (sines, radius_bits, angle_bits) = (&mut sines[..n], &radius_bits[..n], &angle_bits[..n]);
    for i in 0..n {
        // (0, 1] for the radius (ln 0 is not), [−1, 1) for the angle over π.
        let u = ((radius_bits[i] >> 8) as i32 + 1) as f32 * UNIT;
        let x = ((angle_bits[i] >> 8) as i32) as f32 * (2.0 * UNIT) - 1.0;
        let radius = (-2.0 * lanes::ln_f32(u)).sqrt();
        let (s, c) = lanes::sin_cos_pi(x);
        cosines[i] = radius * c;
        sines[i] = radius * s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::SmallRng;

    /// Moments, tails and the shares within 1σ, 2σ and 3σ of `fill_normals`' draws
    /// against the standard normal's, to within their sampling error; odd lengths
    /// (a partial batch) included.
    #[test]
    fn fill_normals_draws_standard_normals() {
        let mut rng = LaneRng::from_rng(&mut SmallRng::seed_from_u64(9));
        let mut draws = Vec::new();
        let mut buf = [0.0; 37];
        while draws.len() < 400_000 {
            fill_normals(&mut rng, &mut buf);
            draws.extend_from_slice(&buf);
        }
        let n = draws.len() as f64;
        let mean = draws.iter().sum::<f64>() / n;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n;
        let skew = draws.iter().map(|d| (d - mean).powi(3)).sum::<f64>() / n;
        let kurt = draws.iter().map(|d| (d - mean).powi(4)).sum::<f64>() / n / (var * var);
        assert!(mean.abs() < 0.005, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        assert!(skew.abs() < 0.02, "skewness {skew}");
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        let share = |k: f64| draws.iter().filter(|d| d.abs() <= k).count() as f64 / n;
        for (k, normal) in [(1.0, 0.6827), (2.0, 0.9545), (3.0, 0.9973)] {
            assert!(
                (share(k) - normal).abs() < 0.003,
                "within {k}σ: {}",
                share(k)
            );
        }
        assert!(draws.iter().all(|d| d.is_finite() && d.abs() < 6.0));
        // Consecutive draws are uncorrelated (the cosine and sine of one pair too).
        let lag1 = draws.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / n;
        let mut block = [0.0; 2 * NORMAL_WORDS];
        let mut pair = 0.0;
        for _ in 0..20_000 {
            fill_normals(&mut rng, &mut block);
            pair += block[0] * block[NORMAL_WORDS] / 20_000.0;
        }
        assert!(
            lag1.abs() < 0.01 && pair.abs() < 0.02,
            "lag1 {lag1}, pair {pair}"
        );
    }

    /// The lanes follow the reference xoshiro128++ (its first words from a known
    /// state, computed by the scalar algorithm here), each lane its own stream.
    #[test]
    fn lane_rng_is_xoshiro128_plus_plus_per_lane() {
        let mut seeder = SmallRng::seed_from_u64(3);
        let mut lanes = LaneRng::from_rng(&mut seeder);
        let start = lanes.state;
        let mut out = [0u32; RNG_LANES * 5 + 3];
        lanes.fill(&mut out);
        for lane in 0..RNG_LANES {
            let mut s = start.map(|word| word[lane]);
            for step in 0..6 {
                let expected = s[0].wrapping_add(s[3]).rotate_left(7).wrapping_add(s[0]);
                let t = s[1] << 9;
                s[2] ^= s[0];
                s[3] ^= s[1];
                s[1] ^= s[2];
                s[0] ^= s[3];
                s[2] ^= t;
                s[3] = s[3].rotate_left(11);
                if let Some(&got) = out.get(step * RNG_LANES + lane) {
                    assert_eq!(got, expected, "lane {lane}, step {step}");
                }
            }
        }
        assert_ne!(out[0], out[1], "lanes differ");
    }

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
