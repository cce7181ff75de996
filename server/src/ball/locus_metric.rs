//! A sampled locus curve (the goal + ball relation's spiral) and its likelihood metric:
//! the squared Mahalanobis distance of a ball hypothesis to the curve, with each
//! vertex's own σ along and across its view ray.
//!
//! Vertices and segments are evaluated, without branches, in fixed-size lanes the
//! compiler vectorizes, a chunk of them at a time; a chunk that cannot score below the
//! likelihood's cap where the point lies (its reach box) is skipped. Single points
//! (the ball track's Newton steps and the Laplace curvature, which take finite
//! differences) use f64, over every chunk when none in reach scores below the cap;
//! whole particle sets use f32, one particle a lane, over the chunks some particle of
//! the block can reach. f32 z² differs from f64 by about 1e-3 where it matters
//! (z² ≤ 16), far below the likelihood's own uncertainty.

use crate::particles::likelihood::{OUTLIER_Z2, robust_cost_z2};
use locus_field::geometry::Vec2;
use num_traits::{AsPrimitive, Float};

/// f64 lanes of the single-point search (one AVX-512 register).
const F64_LANES: usize = 8;
/// Vertices per chunk of the f32 metric: the particle-set search skips or searches a
/// chunk as a whole, and the f32 single-point search (tests) takes it in lanes.
const F32_LANES: usize = 8;
/// Offset that moves invalid and padding vertices out of every search, m.
const FAR_M: f64 = 1e6;
/// Search results above this come only from far-away vertices: no valid vertex.
const NO_VERTEX_Z2: f64 = 1e11;

/// A sampled curve with possibly missing pieces (vertices outside the carpet), and
/// optionally the unit view-ray direction of each vertex and its σ along and across
/// that ray, with the metric built from them by `prepare_metric`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Polyline {
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    pub valid: Vec<bool>,
    pub ux: Vec<f64>,
    pub uy: Vec<f64>,
    /// σ along and across each vertex's ray, m (any positive value where invalid).
    pub along: Vec<f64>,
    pub across: Vec<f64>,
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
    /// Per chunk of lanes, where its vertices and segments can score below the
    /// likelihood's cap (`ChunkReach`), so the searches skip the others.
    reach: Vec<ChunkReach<T>>,
}

/// A box, in a frame turned to the mean view ray of a chunk of vertices, that holds
/// every point whose z² to one of the chunk's vertices or segments is below
/// `OUTLIER_Z2`: that region is each segment swept by its start vertex's ellipse
/// (√OUTLIER_Z2·σ along and across the vertex's ray), and its extent along a
/// direction is the ellipse's support there. The rays of neighbouring vertices turn
/// slowly, so the box is long along them and narrow across (σ across is a few mm).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct ChunkReach<T> {
    /// The frame's unit direction (the chunk's mean ray).
    ux: T,
    uy: T,
    /// Bounds along (a) and across (c) the direction; empty (lo > hi) if no vertex
    /// of the chunk is valid.
    a_lo: T,
    a_hi: T,
    c_lo: T,
    c_hi: T,
}

impl ChunkReach<f64> {
    fn new(line: &Polyline, origin: Vec2, chunk: std::ops::Range<usize>) -> Self {
        let n = line.xs.len();
        let valid = |i: usize| i < n && line.valid[i];
        let (mut ux, mut uy) = (0.0, 0.0);
        for i in chunk.clone().filter(|&i| valid(i)) {
            (ux, uy) = (ux + line.ux[i], uy + line.uy[i]);
        }
        let norm = ux.hypot(uy);
        (ux, uy) = if norm > 1e-9 {
            (ux / norm, uy / norm)
        } else {
            (1.0, 0.0)
        };
        let frame = |x: f64, y: f64| {
            let (x, y) = (x - origin.x, y - origin.y);
            (x * ux + y * uy, x * uy - y * ux)
        };
        let reach_z = OUTLIER_Z2.sqrt();
        // Margin for the f32 evaluation, m.
        let margin = 1e-3;
        let mut r = Self {
            ux,
            uy,
            a_lo: f64::INFINITY,
            a_hi: f64::NEG_INFINITY,
            c_lo: f64::INFINITY,
            c_hi: f64::NEG_INFINITY,
        };
        for i in chunk.filter(|&i| valid(i)) {
            // The vertex's ray in the frame: cos and sin of its turn from the mean.
            let (cos, sin) = (
                line.ux[i] * ux + line.uy[i] * uy,
                line.ux[i] * uy - line.uy[i] * ux,
            );
            let (along, across) = (line.along[i], line.across[i]);
            let grow_a = reach_z * (along * cos).hypot(across * sin) * (1.0 + 1e-3) + margin;
            let grow_c = reach_z * (along * sin).hypot(across * cos) * (1.0 + 1e-3) + margin;
            let ends = if valid(i + 1) { i..i + 2 } else { i..i + 1 };
            for j in ends {
                let (a, c) = frame(line.xs[j], line.ys[j]);
                r.a_lo = r.a_lo.min(a - grow_a);
                r.a_hi = r.a_hi.max(a + grow_a);
                r.c_lo = r.c_lo.min(c - grow_c);
                r.c_hi = r.c_hi.max(c + grow_c);
            }
        }
        r
    }

    fn as_<T: Copy + 'static>(&self) -> ChunkReach<T>
    where
        f64: AsPrimitive<T>,
    {
        ChunkReach {
            ux: self.ux.as_(),
            uy: self.uy.as_(),
            a_lo: self.a_lo.as_(),
            a_hi: self.a_hi.as_(),
            c_lo: self.c_lo.as_(),
            c_hi: self.c_hi.as_(),
        }
    }
}

impl<T: Float> ChunkReach<T> {
    /// Whether the point (relative to the metric's origin) lies in the box.
    #[inline(always)]
    fn holds(&self, px: T, py: T) -> bool {
        let a = px * self.ux + py * self.uy;
        let c = px * self.uy - py * self.ux;
        (a >= self.a_lo) & (a <= self.a_hi) & (c >= self.c_lo) & (c <= self.c_hi)
    }
}

impl ChunkReach<f32> {
    /// Whether any of the points (relative to the metric's origin) lies in the box.
    #[inline(always)]
    fn holds_any<const P: usize>(&self, px: &[f32; P], py: &[f32; P]) -> bool {
        let mut any = false;
        for j in 0..P {
            let a = px[j] * self.ux + py[j] * self.uy;
            let c = px[j] * self.uy - py[j] * self.ux;
            any |= (a >= self.a_lo) & (a <= self.a_hi) & (c >= self.c_lo) & (c <= self.c_hi);
        }
        any
    }
}

impl<T> VertexMetrics<T>
where
    T: Float + 'static,
    f64: AsPrimitive<T>,
{
    /// `with_reach`: also the chunks' `reach`, so searches skip chunks out of reach.
    fn new(line: &Polyline, lanes: usize, with_reach: bool) -> Self {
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
            reach: Vec::new(),
        };
        for i in 0..n {
            let (along, across) = (line.along[i], line.across[i]);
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
        if with_reach {
            for start in (0..m.x.len()).step_by(lanes) {
                m.reach
                    .push(ChunkReach::new(line, origin, start..start + lanes).as_());
            }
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
        let cap: T = OUTLIER_Z2.as_();
        // The chunks whose reach holds the point first: if one of them scores below
        // the cap, no chunk out of reach (all ≥ the cap there) can beat it. Otherwise
        // every chunk, for the exact value beyond the cap.
        if self.reach.len() * L == self.x.len() {
            let near = self
                .reach
                .iter()
                .enumerate()
                .filter(|(_, r)| r.holds(px, py));
            let best = self.min_z2_over::<L, FUSED>(px, py, near.map(|(c, _)| c));
            if best < cap {
                return best.as_();
            }
        }
        self.min_z2_all::<L, FUSED>(p)
    }

    /// `min_z2` over every chunk, none skipped.
    fn min_z2_all<const L: usize, const FUSED: bool>(&self, p: Vec2) -> f64
    where
        T: AsPrimitive<f64>,
    {
        let (px, py): (T, T) = ((p.x - self.origin.x).as_(), (p.y - self.origin.y).as_());
        let best: f64 = self
            .min_z2_over::<L, FUSED>(px, py, 0..self.x.len() / L)
            .as_();
        if best > NO_VERTEX_Z2 {
            f64::INFINITY
        } else {
            best
        }
    }

    /// The smallest z² at (`px`, `py`) over the vertices and segments of `chunks`
    /// (of `L` vertices each); ∞ for none.
    #[inline(always)]
    fn min_z2_over<const L: usize, const FUSED: bool>(
        &self,
        px: T,
        py: T,
        chunks: impl Iterator<Item = usize>,
    ) -> T {
        // a·b + c.
        let madd = |a: T, b: T, c: T| if FUSED { a.mul_add(b, c) } else { a * b + c };
        let mut lane_best = [T::infinity(); L];
        for c in chunks {
            let r = c * L..(c + 1) * L;
            let (x, y) = (&self.x[r.clone()], &self.y[r.clone()]);
            let (ax, ay) = (&self.ax[r.clone()], &self.ay[r.clone()]);
            let (cx, cy) = (&self.cx[r.clone()], &self.cy[r.clone()]);
            let (ka, kc) = (&self.ka[r.clone()], &self.kc[r.clone()]);
            let (ss, half_inv_ss) = (&self.ss[r.clone()], &self.half_inv_ss[r]);
            for k in 0..L {
                let metric = [
                    ax[k],
                    ay[k],
                    cx[k],
                    cy[k],
                    ka[k],
                    kc[k],
                    ss[k],
                    half_inv_ss[k],
                ];
                let v = segment_z2(&madd, px - x[k], py - y[k], metric);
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
        lane_best[0]
    }
}

/// z² of the offset (`ex`, `ey`) from a vertex to the nearest point of its segment,
/// in the vertex's metric [a_x, a_y, c_x, c_y, k_a, k_c, ss, 1/(2·ss)] (see
/// `VertexMetrics`); the one formula of every search, in any precision. `madd`:
/// a·b + c, fused or not.
#[inline(always)]
fn segment_z2<T: Float>(madd: &impl Fn(T, T, T) -> T, ex: T, ey: T, metric: [T; 8]) -> T {
    let [ax, ay, cx, cy, ka, kc, ss, half_inv_ss] = metric;
    // Normalized errors along and across the ray.
    let (za, zc) = (madd(ex, ax, ey * ay), madd(ex, cx, -(ey * cy)));
    // |z − t·s|² = z·z − t·(2 z·s) + t²·(s·s), t clamped to the segment.
    let es2 = madd(za, ka, zc * kc);
    let u = es2 * half_inv_ss;
    let t = if u < T::zero() {
        T::zero()
    } else if u > T::one() {
        T::one()
    } else {
        u
    };
    madd(za, za, madd(zc, zc, t * madd(t, ss, -es2)))
}

impl Polyline {
    /// Precomputes the metric for `mahalanobis2` and `subtract_costs` from the
    /// vertices' rays and σ.
    pub fn prepare_metric(&mut self) {
        // The reach boxes, which let searches skip chunks, assume unit rays.
        debug_assert!(
            (0..self.xs.len())
                .filter(|&i| self.valid[i])
                .all(|i| (self.ux[i].hypot(self.uy[i]) - 1.0).abs() < 1e-9),
            "view rays must be unit vectors"
        );
        self.fine = VertexMetrics::new(self, F64_LANES, true);
        self.fast = VertexMetrics::new(self, F32_LANES, true);
    }

    /// Squared Mahalanobis distance from `p` to the curve in the metric of
    /// `prepare_metric` (each vertex's σ along and across its ray): the exact minimum over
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

/// Particles per block of the particle-set search: four AVX2 vectors (fewer leave
/// the compiler to 128-bit lanes; more search chunks a block needs only in part).
const PARTICLE_LANES: usize = 32;

/// `Polyline::subtract_costs`, compiled for AVX-512, AVX2 or the baseline, whichever
/// the CPU has; with FMA its multiply-adds are fused (z² then differs from the
/// baseline's in the last bits). Particles go in blocks of `PARTICLE_LANES`, one per
/// lane; a chunk of vertices is searched only for blocks with a particle in its
/// `reach`, which leaves every cost below the cap as it is (a converged ball near one
/// piece of the curve skips most of it).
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
    const P: usize = PARTICLE_LANES;
    // a·b + c.
    let madd = |a: f32, b: f32, c: f32| if fused { a.mul_add(b, c) } else { a * b + c };
    let cap = OUTLIER_Z2 as f32;
    for ((lw, bx), by) in log_w.chunks_mut(P).zip(xs.chunks(P)).zip(ys.chunks(P)) {
        // Padding lanes sit far away: they find nothing and are not stored.
        let (mut px, mut py) = ([FAR_M as f32; P], [FAR_M as f32; P]);
        for (j, (&x, &y)) in bx.iter().zip(by).enumerate() {
            px[j] = (x - metric.origin.x) as f32;
            py[j] = (y - metric.origin.y) as f32;
        }
        let mut best = [cap; P];
        for (c, reach) in metric.reach.iter().enumerate() {
            if !reach.holds_any(&px, &py) {
                continue;
            }
            for k in c * F32_LANES..(c + 1) * F32_LANES {
                let (x, y) = (metric.x[k], metric.y[k]);
                let vertex = [
                    metric.ax[k],
                    metric.ay[k],
                    metric.cx[k],
                    metric.cy[k],
                    metric.ka[k],
                    metric.kc[k],
                    metric.ss[k],
                    metric.half_inv_ss[k],
                ];
                let mut v = [0.0f32; P];
                for j in 0..P {
                    v[j] = segment_z2(&madd, px[j] - x, py[j] - y, vertex);
                }
                for j in 0..P {
                    best[j] = best[j].min(v[j]);
                }
            }
        }
        for (w, &z2) in lw.iter_mut().zip(&best) {
            *w -= robust_cost_z2(f64::from(z2));
        }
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
    use crate::ball::relations::{Locus, Relation, goal_ball_relation};
    use crate::frame::{BallPercept, GoalPercept};
    use crate::particles::likelihood::robust_cost_z2;
    use locus_field::geometry::Pose2;
    use locus_field::map::FieldMap;
    use locus_field::presets::four_legged_2005;
    use locus_field::sensor_model::SensorModel;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The goal + ball relation a robot at a random pose makes of exact percepts of
    /// the goal `pick_goal` picks and of a random ball (None where it sees no arc), and that ball.
    fn random_goal_relation(
        map: &FieldMap,
        rng: &mut StdRng,
        pick_goal: impl FnOnce(&mut StdRng) -> usize,
    ) -> (Option<Relation>, Vec2) {
        let pose = Pose2::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-1.5..1.5),
            rng.random_range(-0.5..0.5),
        );
        let goal = pick_goal(rng);
        let g = &map.goals[goal];
        let ball = Vec2::new(rng.random_range(-2.0..2.5), rng.random_range(-1.5..1.5));
        let r = pose.to_robot(ball);
        let percept = GoalPercept {
            goal,
            left_post_bearing: Some(pose.bearing_to(g.left())),
            right_post_bearing: Some(pose.bearing_to(g.right())),
        };
        let seen = BallPercept {
            bearing: r.y.atan2(r.x),
            distance: r.norm(),
            width_derived: false,
        };
        let relation = goal_ball_relation(map, &percept, &seen, &SensorModel::default());
        (relation, ball)
    }

    #[test]
    fn particle_set_costs_match_single_point_costs() {
        let map = four_legged_2005();
        let mut rng = StdRng::seed_from_u64(7);
        let mut checked = 0;
        for _ in 0..20 {
            let (Some(rel), ball) = random_goal_relation(&map, &mut rng, |_| 0) else {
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
                let fused = line.fast.min_z2_all::<F32_LANES, true>(p).min(16.0);
                let plain = line.fast.min_z2_all::<F32_LANES, false>(p).min(16.0);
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

    /// The culled particle search gives the very bits of the full f32 search, capped
    /// as the filter caps it, and the culled single-point search those of the full
    /// f64 one — also for points on the edge of where a vertex or a
    /// segment stops counting (z² ≈ 16 on its start vertex's 4σ ellipse), where a
    /// chunk skipped by mistake would show.
    #[test]
    fn culling_changes_no_cost_even_at_the_edge_of_reach() {
        let map = four_legged_2005();
        let mut rng = StdRng::seed_from_u64(11);
        let mut checked = 0;
        for _ in 0..30 {
            let (Some(rel), ball) = random_goal_relation(&map, &mut rng, |r| r.random_range(0..2))
            else {
                continue;
            };
            let Locus::Polyline(line) = &rel.locus else {
                panic!("goal locus is a polyline")
            };
            let (mut xs, mut ys) = (Vec::new(), Vec::new());
            let n = line.xs.len();
            for i in (0..n).filter(|&i| line.valid[i]) {
                let (along, across) = (line.along[i], line.across[i]);
                let v = Vec2::new(line.xs[i], line.ys[i]);
                let (u, perp) = (
                    Vec2::new(line.ux[i], line.uy[i]),
                    Vec2::new(-line.uy[i], line.ux[i]),
                );
                // The vertex, and the middle of its segment when there is one.
                let mut centres = vec![v];
                if i + 1 < n && line.valid[i + 1] {
                    centres.push(0.5 * (v + Vec2::new(line.xs[i + 1], line.ys[i + 1])));
                }
                for c in centres {
                    for k in 0..8 {
                        let phi =
                            k as f64 * std::f64::consts::FRAC_PI_4 + rng.random_range(0.0..0.3);
                        for scale in [0.98, 0.995, 1.0, 1.005, 1.02] {
                            let e =
                                4.0 * scale * (along * phi.cos() * u + across * phi.sin() * perp);
                            xs.push(c.x + e.x);
                            ys.push(c.y + e.y);
                        }
                    }
                }
            }
            for _ in 0..200 {
                xs.push(ball.x + rng.random_range(-3.0..3.0));
                ys.push(ball.y + rng.random_range(-3.0..3.0));
            }
            let mut batch = vec![0.0; xs.len()];
            line.subtract_costs(&xs, &ys, &mut batch);
            for i in 0..xs.len() {
                let p = Vec2::new(xs[i], ys[i]);
                let full = |z2: f64| -robust_cost_z2(z2);
                let fused = full(line.fast.min_z2_all::<F32_LANES, true>(p));
                let plain = full(line.fast.min_z2_all::<F32_LANES, false>(p));
                // The single-point search skips chunks too, and must give the bits of
                // the search over all of them, below the cap and beyond it.
                let single = line.mahalanobis2(p);
                let single_all = line.fine.min_z2_all::<F64_LANES, false>(p);
                assert!(
                    single.to_bits() == single_all.to_bits(),
                    "culled single point {single} full {single_all} at ({}, {})",
                    xs[i],
                    ys[i]
                );
                assert!(
                    batch[i] == fused || batch[i] == plain,
                    "culled {} full {fused} / {plain} at ({}, {})",
                    batch[i],
                    xs[i],
                    ys[i]
                );
            }
            checked += 1;
        }
        assert!(checked >= 10, "only {checked} goal relations");
    }
}
