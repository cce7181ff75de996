//! Reductions over particle arrays in independent lanes. A floating-point sum or
//! running min/max is one dependency chain (the compiler may not reorder it), so its
//! speed is one addition's latency per element; four partial results in turn run
//! four times as fast and vectorize. Results agree with the serial ones to rounding.
//! Also the exp, log and sin/cos polynomials the filters' vector loops use (no
//! library call, so those loops vectorize).

/// Partial results per reduction.
pub const LANES: usize = 4;

/// Independent sums per pass of a multiversioned kernel (`reweight`'s): eight f64,
/// one AVX-512 vector.
pub const VECTOR_WIDTH: usize = 8;

/// e^x for f32 without a library call, so a loop of it vectorizes (in a
/// multiversioned kernel, on the CPU's widest lanes): x = n·ln 2 + r with |r| ≤ ½ ln 2
/// (n rounded by the 1.5·2²³ trick: no `floor`, a library call on the baseline
/// x86-64), e^r by its Taylor series to r⁶, 2ⁿ from the exponent bits. Relative error
/// below 3e-7; x is clamped to [−87, 88] (the normal range: far below, the tiny
/// e^−87 instead of 0).
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let series = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // n is also in the low bits of `shifted` (its unit is 1 in [2²³, 2²⁴)): integer
    // operations, where a float-to-int cast would stay scalar.
    let biased = shifted
        .to_bits()
        .wrapping_sub(ROUND.to_bits())
        .wrapping_add(127);
    series * f32::from_bits(biased << 23)
}

/// ln x for a positive normal f32 without a library call, so a loop of it
/// vectorizes: x = m·2^e with m in (√½, √2], ln m = 2·atanh((m − 1)/(m + 1)) by its
/// series to t⁷ (relative error below 1e-7 there). Not for 0, subnormals or ∞ (the
/// callers' variance floor keeps them out).
#[inline(always)]
pub fn ln_f32(x: f32) -> f32 {
    debug_assert!(x.is_normal() && x > 0.0, "ln_f32({x})");
    let bits = x.to_bits();
    // Exponent and mantissa with the mantissa's top bit folded so m < √2.
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    let m = if big { 0.5 * m } else { m };
    let e = (e + i32::from(big)) as f32;
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = t * (2.0 + t2 * (2.0 / 3.0 + t2 * (2.0 / 5.0 + t2 * (2.0 / 7.0))));
    e * std::f32::consts::LN_2 + series
}

/// Σ f(v) over the slice.
#[inline]
pub fn sum_by(v: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let mut acc = [0.0; LANES];
    let mut chunks = v.chunks_exact(LANES);
    for chunk in &mut chunks {
        for k in 0..LANES {
            acc[k] += f(chunk[k]);
        }
    }
    for &x in chunks.remainder() {
        acc[0] += f(x);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Σ v.
#[inline]
pub fn sum(v: &[f64]) -> f64 {
    sum_by(v, |x| x)
}

/// Σ f(i) over the indices, for `K` sums at once (each in its own lanes).
#[inline]
pub fn sum_over<const K: usize>(indices: &[usize], f: impl Fn(usize) -> [f64; K]) -> [f64; K] {
    sum_range(indices.len(), |k| f(indices[k]))
}

/// Σ f(i) for i in 0..n, for `K` sums at once (each in its own lanes).
#[inline]
pub fn sum_range<const K: usize>(n: usize, f: impl Fn(usize) -> [f64; K]) -> [f64; K] {
    let mut acc = [[0.0; K]; LANES];
    let whole = n - n % LANES;
    for start in (0..whole).step_by(LANES) {
        for (lane, a) in acc.iter_mut().enumerate() {
            for (s, v) in a.iter_mut().zip(f(start + lane)) {
                *s += v;
            }
        }
    }
    for i in whole..n {
        for (s, v) in acc[0].iter_mut().zip(f(i)) {
            *s += v;
        }
    }
    std::array::from_fn(|k| (acc[0][k] + acc[1][k]) + (acc[2][k] + acc[3][k]))
}

/// Smallest and largest value (∞ and −∞ for an empty slice).
pub fn min_max(v: &[f64]) -> (f64, f64) {
    let mut lo = [f64::INFINITY; LANES];
    let mut hi = [f64::NEG_INFINITY; LANES];
    let mut chunks = v.chunks_exact(LANES);
    for chunk in &mut chunks {
        for k in 0..LANES {
            lo[k] = if chunk[k] < lo[k] { chunk[k] } else { lo[k] };
            hi[k] = if chunk[k] > hi[k] { chunk[k] } else { hi[k] };
        }
    }
    for &x in chunks.remainder() {
        lo[0] = lo[0].min(x);
        hi[0] = hi[0].max(x);
    }
    (
        lo.into_iter().fold(f64::INFINITY, f64::min),
        hi.into_iter().fold(f64::NEG_INFINITY, f64::max),
    )
}

/// sin(πx) and cos(πx) for x in [−1, 1], branch-free: reduced to y in [−½, ½]
/// (sin and cos change sign over half a turn), then their Taylor series to y¹¹ and
/// y¹² (error below 1e-6).
#[inline(always)]
pub fn sin_cos_pi(x: f32) -> (f32, f32) {
    use std::f32::consts::PI;
    let far = x.abs() > 0.5;
    let y = if far { x - 1.0f32.copysign(x) } else { x };
    let sign = if far { -1.0 } else { 1.0 };
    let a = PI * y;
    let a2 = a * a;
    let sin = a
        * (1.0
            - a2 * (1.0 / 6.0)
                * (1.0
                    - a2 * (1.0 / 20.0)
                        * (1.0
                            - a2 * (1.0 / 42.0)
                                * (1.0 - a2 * (1.0 / 72.0) * (1.0 - a2 * (1.0 / 110.0))))));
    let cos = 1.0
        - a2 * 0.5
            * (1.0
                - a2 * (1.0 / 12.0)
                    * (1.0
                        - a2 * (1.0 / 30.0)
                            * (1.0
                                - a2 * (1.0 / 56.0)
                                    * (1.0 - a2 * (1.0 / 90.0) * (1.0 - a2 * (1.0 / 132.0))))));
    (sign * sin, sign * cos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reductions_match_the_serial_ones() {
        for n in [0, 1, 3, 4, 5, 17, 1000] {
            let v: Vec<f64> = (0..n)
                .map(|i| ((i * 37) % 101) as f64 * 0.25 - 7.0)
                .collect();
            let serial: f64 = v.iter().sum();
            assert!((sum(&v) - serial).abs() < 1e-9, "n {n}");
            let squares: f64 = v.iter().map(|x| x * x).sum();
            assert!((sum_by(&v, |x| x * x) - squares).abs() < 1e-9, "n {n}");
            let idx: Vec<usize> = (0..n).rev().collect();
            let [a, b] = sum_over(&idx, |i| [v[i], 1.0]);
            assert!((a - serial).abs() < 1e-9 && b == n as f64, "n {n}");
            let (lo, hi) = min_max(&v);
            assert_eq!(lo, v.iter().copied().fold(f64::INFINITY, f64::min));
            assert_eq!(hi, v.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        }
    }

    #[test]
    fn exp_without_a_library_call_matches_exp() {
        let mut worst = 0.0f64;
        for k in 0..=349_000 {
            let x = -87.0 + k as f32 * 0.0005;
            let (fast, exact) = (f64::from(exp_f32(x)), f64::from(x).exp());
            worst = worst.max((fast / exact - 1.0).abs());
        }
        assert!(worst < 3e-7, "largest relative error {worst}");
        assert!(exp_f32(-1e30) > 0.0 && exp_f32(-1e30) < 1e-37);
        assert!(exp_f32(f32::NEG_INFINITY) < 1e-37);
        assert!((exp_f32(0.0) - 1.0).abs() < 1e-7);
    }

    /// The polynomial sin/cos of the Box–Muller angle agree with libm's over the
    /// whole range, the reduction's seams at ±½ included.
    #[test]
    fn sin_cos_pi_matches_libm() {
        let worst = (0..=200_000)
            .map(|k| -1.0 + k as f64 / 100_000.0)
            .map(|x: f64| {
                let (s, c) = sin_cos_pi(x as f32);
                let (es, ec) = (std::f64::consts::PI * x).sin_cos();
                (f64::from(s) - es).abs().max((f64::from(c) - ec).abs())
            })
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "largest error {worst}");
    }

    #[test]
    fn ln_without_a_library_call_matches_ln() {
        let mut x = 1e-6f32;
        while x < 1e6 {
            let (fast, exact) = (ln_f32(x), f64::from(x).ln());
            assert!(
                (f64::from(fast) - exact).abs() < 2e-6 * exact.abs().max(1.0),
                "ln {x}: {fast} vs {exact}"
            );
            x *= 1.0137;
        }
    }
}
