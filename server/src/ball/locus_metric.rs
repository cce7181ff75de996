//! A sampled locus curve (the goal + ball relation's spiral) and its likelihood metric:
//! the squared Mahalanobis distance of a ball hypothesis to the curve, with σ along
//! and across each vertex's view ray.
//!
//! Every vertex and every segment is evaluated, without branches, in fixed-size lanes
//! the compiler vectorizes. Single points (the ball track's Newton steps, which take
//! finite differences) use f64; whole particle sets use f32 in twice the lanes, whose
//! z² differs from f64 by about 1e-3 where it matters (z² ≤ 16), far below the
//! likelihood's own uncertainty.

use crate::particles::likelihood::robust_cost_z2;
use locus_field::geometry::Vec2;
use num_traits::{AsPrimitive, Float};

/// f64 lanes of the single-point search (one AVX-512 register).
const F64_LANES: usize = 8;
/// f32 lanes of the particle-set search (both powers of two).
const F32_LANES: usize = 16;
/// Offset that moves invalid and padding vertices out of every search, m.
const FAR_M: f64 = 1e6;
/// Search results above this come only from far-away vertices: no valid vertex.
const NO_VERTEX_Z2: f64 = 1e11;

/// A sampled curve with possibly missing pieces (vertices outside the carpet), and
/// optionally the unit view-ray direction of each vertex with the metric built from
/// them by `prepare_metric`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Polyline {
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    pub valid: Vec<bool>,
    pub ux: Vec<f64>,
    pub uy: Vec<f64>,
    fine: VertexMetrics<f64>,
    fast: VertexMetrics<f32>,
}

/// The metric in one precision, per vertex as a structure of arrays padded to whole
/// chunks: the position relative to `origin` (invalid ones moved far away); the ray
/// direction divided by σ along it (a) and by σ across it (c), so the normalized
/// errors along and across are e·a and e×c; and the segment s to the next vertex in
/// those coordinates: k = 2·(s·a, s×c), ss = |s|² there and 1/(2·ss) (all 0 where no
/// segment starts).
#[derive(Debug, Clone, PartialEq, Default)]
struct VertexMetrics<T> {
    origin: Vec2,
    x: Vec<T>,
    y: Vec<T>,
    ax: Vec<T>,
    ay: Vec<T>,
    cx: Vec<T>,
    cy: Vec<T>,
    ka: Vec<T>,
    kc: Vec<T>,
    ss: Vec<T>,
    half_inv_ss: Vec<T>,
}

impl<T> VertexMetrics<T>
where
    T: Float + 'static,
    f64: AsPrimitive<T>,
{
    fn new(line: &Polyline, along: f64, across: f64, lanes: usize) -> Self {
        let n = line.xs.len();
        let origin = (0..n)
            .find(|&i| line.valid[i])
            .map_or(Vec2::zeros(), |i| Vec2::new(line.xs[i], line.ys[i]));
        let mut m = Self {
            origin,
            x: Vec::new(),
            y: Vec::new(),
            ax: Vec::new(),
            ay: Vec::new(),
            cx: Vec::new(),
            cy: Vec::new(),
            ka: Vec::new(),
            kc: Vec::new(),
            ss: Vec::new(),
            half_inv_ss: Vec::new(),
        };
        for i in 0..n {
            let (ax, ay) = (line.ux[i] / along, line.uy[i] / along);
            let (cx, cy) = (line.uy[i] / across, line.ux[i] / across);
            let (mut ka, mut kc, mut ss) = (0.0, 0.0, 0.0);
            if i + 1 < n && line.valid[i] && line.valid[i + 1] {
                let (sx, sy) = (line.xs[i + 1] - line.xs[i], line.ys[i + 1] - line.ys[i]);
                let (sa, sc) = (sx * ax + sy * ay, sx * cx - sy * cy);
                (ka, kc) = (2.0 * sa, 2.0 * sc);
                ss = sa * sa + sc * sc;
            }
            let far = if line.valid[i] { 0.0 } else { FAR_M };
            let (x, y) = (line.xs[i] - origin.x + far, line.ys[i] - origin.y + far);
            m.push([x, y, ax, ay, cx, cy, ka, kc, ss]);
        }
        // Padding to whole chunks: far-away vertices that never win.
        while !m.x.len().is_multiple_of(lanes) {
            m.push([FAR_M, FAR_M, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        }
        m
    }

    fn push(&mut self, [x, y, ax, ay, cx, cy, ka, kc, ss]: [f64; 9]) {
        let half_inv = if ss > 0.0 { 0.5 / ss } else { 0.0 };
        for (v, value) in [
            (&mut self.x, x),
            (&mut self.y, y),
            (&mut self.ax, ax),
            (&mut self.ay, ay),
            (&mut self.cx, cx),
            (&mut self.cy, cy),
            (&mut self.ka, ka),
            (&mut self.kc, kc),
            (&mut self.ss, ss),
            (&mut self.half_inv_ss, half_inv),
        ] {
            v.push(value.as_());
        }
    }

    /// The smallest z² over all vertices and segments at `p`, in `L` lanes; `FUSED`:
    /// with fused multiply-adds (only where the CPU has them: elsewhere they are
    /// library calls).
    #[inline(always)]
    fn min_z2<const L: usize, const FUSED: bool>(&self, p: Vec2) -> f64
    where
        T: AsPrimitive<f64>,
    {
        let (px, py): (T, T) = ((p.x - self.origin.x).as_(), (p.y - self.origin.y).as_());
        let (zero, one) = (T::zero(), T::one());
        // a·b + c.
        let madd = |a: T, b: T, c: T| if FUSED { a.mul_add(b, c) } else { a * b + c };
        let mut lane_best = [T::infinity(); L];
        let chunks = self
            .x
            .chunks_exact(L)
            .zip(self.y.chunks_exact(L))
            .zip(self.ax.chunks_exact(L))
            .zip(self.ay.chunks_exact(L))
            .zip(self.cx.chunks_exact(L))
            .zip(self.cy.chunks_exact(L))
            .zip(self.ka.chunks_exact(L))
            .zip(self.kc.chunks_exact(L))
            .zip(self.ss.chunks_exact(L))
            .zip(self.half_inv_ss.chunks_exact(L));
        for (((((((((x, y), ax), ay), cx), cy), ka), kc), ss), half_inv_ss) in chunks {
            for k in 0..L {
                let (ex, ey) = (px - x[k], py - y[k]);
                // Normalized errors along and across the ray.
                let (za, zc) = (madd(ex, ax[k], ey * ay[k]), madd(ex, cx[k], -(ey * cy[k])));
                // |z − t·s|² = z·z − t·(2 z·s) + t²·(s·s), t clamped to the segment.
                let es2 = madd(za, ka[k], zc * kc[k]);
                let u = es2 * half_inv_ss[k];
                let t = if u < zero {
                    zero
                } else if u > one {
                    one
                } else {
                    u
                };
                let v = madd(za, za, madd(zc, zc, t * madd(t, ss[k], -es2)));
                lane_best[k] = if v < lane_best[k] { v } else { lane_best[k] };
            }
        }
        // Pairwise halving in T (a scalar fold with f64's NaN-aware min cost more than
        // the search itself).
        let mut width = L / 2;
        while width > 0 {
            for k in 0..width {
                let other = lane_best[k + width];
                lane_best[k] = if other < lane_best[k] {
                    other
                } else {
                    lane_best[k]
                };
            }
            width /= 2;
        }
        let best: f64 = lane_best[0].as_();
        if best > NO_VERTEX_Z2 {
            f64::INFINITY
        } else {
            best
        }
    }
}

impl Polyline {
    /// Precomputes the metric for `mahalanobis2` and `subtract_costs` with these σ.
    pub fn prepare_metric(&mut self, along: f64, across: f64) {
        self.fine = VertexMetrics::new(self, along, across, F64_LANES);
        self.fast = VertexMetrics::new(self, along, across, F32_LANES);
    }

    /// Squared Mahalanobis distance from `p` to the curve in the metric of
    /// `prepare_metric` (σ along and across each vertex's ray): the exact minimum over
    /// every valid vertex and every segment, each segment measured in the metric of
    /// its start vertex; ∞ if no vertex is valid (or `prepare_metric` has not run).
    pub fn mahalanobis2(&self, p: Vec2) -> f64 {
        single_point_z2(&self.fine, p)
    }

    /// Subtracts the robust cost of the f32 `mahalanobis2` from `log_w[i]` for every
    /// point (`xs[i]`, `ys[i]`).
    pub fn subtract_costs(&self, xs: &[f64], ys: &[f64], log_w: &mut [f64]) {
        subtract_costs(&self.fast, xs, ys, log_w);
    }

    /// Shortest distance from `p` to the valid part of the curve (∞ if none).
    ///
    /// Finds the nearest valid vertex, then the exact distance to the segments on either
    /// side of it: exact except where two far-apart pieces of the curve come within one
    /// vertex spacing of each other.
    pub fn distance(&self, p: Vec2) -> f64 {
        let mut best = f64::INFINITY;
        let mut best_i = usize::MAX;
        for i in 0..self.xs.len() {
            let dx = self.xs[i] - p.x;
            let dy = self.ys[i] - p.y;
            let d2 = dx * dx + dy * dy;
            if self.valid[i] && d2 < best {
                best = d2;
                best_i = i;
            }
        }
        if best_i == usize::MAX {
            return f64::INFINITY;
        }
        let mut d = best.sqrt();
        for (a, b) in [(best_i.wrapping_sub(1), best_i), (best_i, best_i + 1)] {
            if a < self.xs.len() && b < self.xs.len() && self.valid[a] && self.valid[b] {
                d = d.min(segment_distance(
                    p,
                    Vec2::new(self.xs[a], self.ys[a]),
                    Vec2::new(self.xs[b], self.ys[b]),
                ));
            }
        }
        d
    }

    /// Valid vertices, for drawing samples from the locus.
    pub fn valid_points(&self) -> impl Iterator<Item = Vec2> + '_ {
        (0..self.xs.len())
            .filter(|&i| self.valid[i])
            .map(|i| Vec2::new(self.xs[i], self.ys[i]))
    }
}

/// `Polyline::mahalanobis2`, multiversioned like `subtract_costs` (f64 lanes give the
/// same bits in every version: no operation is fused or reordered).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn single_point_z2(metric: &VertexMetrics<f64>, p: Vec2) -> f64 {
    metric.min_z2::<F64_LANES, false>(p)
}

/// `Polyline::subtract_costs`, compiled for AVX-512, AVX2 or the baseline, whichever
/// the CPU has; with FMA its multiply-adds are fused (z² then differs from the
/// baseline's in the last bits).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn subtract_costs(metric: &VertexMetrics<f32>, xs: &[f64], ys: &[f64], log_w: &mut [f64]) {
    let fused = multiversion::target::target_cfg_f!(any(
        all(target_arch = "x86_64", target_feature = "fma"),
        target_arch = "aarch64"
    ));
    for ((lw, &x), &y) in log_w.iter_mut().zip(xs).zip(ys) {
        let p = Vec2::new(x, y);
        let z2 = if fused {
            metric.min_z2::<F32_LANES, true>(p)
        } else {
            metric.min_z2::<F32_LANES, false>(p)
        };
        *lw -= robust_cost_z2(z2);
    }
}

/// Distance from `p` to the segment a–b.
pub fn segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ball::relations::{Locus, goal_ball_relation};
    use crate::frame::{BallPercept, GoalPercept};
    use locus_field::geometry::Pose2;
    use locus_field::presets::four_legged_2005;
    use locus_field::sensor_model::SensorModel;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn particle_set_costs_match_single_point_costs() {
        let map = four_legged_2005();
        let mut rng = StdRng::seed_from_u64(7);
        let mut checked = 0;
        for _ in 0..20 {
            let pose = Pose2::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-0.5..0.5),
            );
            let g = &map.goals[0];
            let ball = Vec2::new(rng.random_range(-2.0..2.5), rng.random_range(-1.5..1.5));
            let r = pose.to_robot(ball);
            let percept = GoalPercept {
                goal: 0,
                left_post_bearing: Some(pose.bearing_to(g.left())),
                right_post_bearing: Some(pose.bearing_to(g.right())),
            };
            let seen = BallPercept {
                bearing: r.y.atan2(r.x),
                distance: r.norm(),
            };
            let Some(rel) = goal_ball_relation(&map, &percept, &seen, &SensorModel::default())
            else {
                continue;
            };
            let Locus::Polyline(line) = &rel.locus else {
                panic!("goal locus is a polyline")
            };
            // Points near the ball (where costs vary) and anywhere on the carpet.
            let (xs, ys): (Vec<f64>, Vec<f64>) = (0..500)
                .map(|k| {
                    let s = if k % 2 == 0 { 0.3 } else { 3.0 };
                    (
                        ball.x + rng.random_range(-s..s),
                        ball.y + rng.random_range(-s..s),
                    )
                })
                .unzip();
            let mut batch = vec![0.0; xs.len()];
            line.subtract_costs(&xs, &ys, &mut batch);
            for i in 0..xs.len() {
                let p = Vec2::new(xs[i], ys[i]);
                let single = robust_cost_z2(line.mahalanobis2(p));
                // Both f32 variants (the CPU runs one of them), capped as the filter does.
                let fused = line.fast.min_z2::<F32_LANES, true>(p).min(16.0);
                let plain = line.fast.min_z2::<F32_LANES, false>(p).min(16.0);
                assert!((fused - plain).abs() < 2e-3, "fused {fused} plain {plain}");
                assert!(
                    (batch[i] + single).abs() < 2e-3,
                    "f32 {} f64 {single} at ({}, {})",
                    -batch[i],
                    xs[i],
                    ys[i]
                );
            }
            checked += 1;
        }
        assert!(checked >= 10, "only {checked} goal relations");
    }
}
