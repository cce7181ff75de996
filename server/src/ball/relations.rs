//! Percept relations (Göhring & Burkhard §II.B): a ball and a landmark seen in one image
//! constrain the ball to a locus on the field, whatever the robot's pose.
//!
//! * flag + ball: a circle of radius d_bf around the flag (law of cosines);
//! * goal + ball: the robot lies on the inscribed-angle arc through both posts, its
//!   heading follows from a post bearing, and the ball sweeps a spiral-like curve;
//! * a well-localized robot's own ball percept: a point with the full covariance the
//!   percept and the robot's pose give it, a Gaussian locus (beyond the paper).
//!
//! Each relation carries its σ for the Gaussian likelihood of the shortest distance δ
//! from a ball hypothesis to the locus (for the goal locus and an own ball percept, of
//! a Mahalanobis distance with σ along and across view rays or axes).

pub use crate::ball::locus_metric::Polyline;
use crate::estimate::principal_axes;
use crate::frame::{BallPercept, FlagPercept, GoalPercept};
use crate::particles::lanes::ln_f32;
use crate::particles::likelihood::{OUTLIER_Z2, robust_cost_z2};
use locus_field::geometry::{Pose2, Rect, Vec2, normalize_angle};
use locus_field::map::FieldMap;
use locus_field::sensor_model::{MIN_DISTANCE_SIGMA, SensorModel};
use nalgebra::{Matrix2x3, Matrix3};

/// Vertices sampled along the goal+ball locus. The chord error at this density is far
/// below the relation's σ (a few mm on a 4-legged field).
pub const GOAL_LOCUS_VERTICES: usize = 48;

/// Smallest σ across a goal locus's view rays, m. Kept small on purpose: a wider σ
/// across the rays lets places where the locus runs along the rays (and so fits any
/// ball distance) outweigh the true crossing (measured in simulation: with 3 cm the
/// true mode of Experiment B lost almost all its mass; with the angle σ it keeps it).
pub const MIN_LATERAL_SIGMA: f64 = 0.005;

/// A locus: where the relation puts the ball.
#[derive(Debug, Clone, PartialEq)]
pub enum Locus {
    /// Circle around `centre`; its σ follows the hypothesis as `growth` says, and
    /// (a flag relation) only the arc that leaves its robot on the carpet is likely.
    Circle {
        centre: Vec2,
        radius: f64,
        growth: SigmaGrowth,
        viewpoint: Option<Viewpoint>,
    },
    /// A sampled curve; segment i joins vertex i and i+1 when both are valid.
    Polyline(Box<Polyline>),
    /// A single point.
    Point(Vec2),
    /// A point known with a 2-D covariance (the ball an own percept implies).
    Gaussian(GaussianLocus),
}

/// A point known with a 2-D covariance (the ball an own percept implies, with its
/// pose's uncertainty), on its principal axes: σ `along` the unit vector `axis` and
/// `across` it. z² is the Mahalanobis distance; new particles on it are drawn from
/// the same Gaussian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianLocus {
    pub mean: Vec2,
    pub axis: Vec2,
    pub along: f64,
    pub across: f64,
}

impl GaussianLocus {
    /// Offsets from the mean along the axis and across it (counter-clockwise).
    #[inline]
    fn components(&self, dx: f64, dy: f64) -> (f64, f64) {
        let u = self.axis;
        (dx * u.x + dy * u.y, dy * u.x - dx * u.y)
    }

    /// Squared Mahalanobis distance of `p` from the mean.
    pub fn z2(&self, p: Vec2) -> f64 {
        let (a, c) = self.components(p.x - self.mean.x, p.y - self.mean.y);
        (a / self.along).powi(2) + (c / self.across).powi(2)
    }

    /// The point `ga` σ along the axis and `gc` σ across it from the mean (standard
    /// normal draws give a sample of the Gaussian).
    pub fn at_sigmas(&self, ga: f64, gc: f64) -> Vec2 {
        let normal = Vec2::new(-self.axis.y, self.axis.x);
        self.mean + self.axis * (self.along * ga) + normal * (self.across * gc)
    }

    /// `Relation::subtract_costs` of this locus: the robust cost of z², in a loop
    /// without branches (it vectorizes).
    fn subtract_costs(&self, xs: &[f64], ys: &[f64], log_w: &mut [f64]) {
        let (ia, ic) = (1.0 / self.along.powi(2), 1.0 / self.across.powi(2));
        for ((lw, &x), &y) in log_w.iter_mut().zip(xs).zip(ys) {
            let (a, c) = self.components(x - self.mean.x, y - self.mean.y);
            *lw -= robust_cost_z2(a * a * ia + c * c * ic);
        }
    }
}

/// Where the robot that saw a flag relation stood, given a ball hypothesis: the
/// image's flag–robot–ball triangle turned and scaled onto the hypothesis puts the
/// robot at `centre + T·(p − centre)`, T the fixed turn-and-scale that takes the
/// image's flag→ball vector to its flag→robot vector (rotation commutes with it, so
/// the robot's unknown heading drops out). The robot stands on the carpet, so the
/// circle is in effect the arc of hypotheses that keep it there — about half the
/// circle for a beacon on the carpet's side line (beyond the paper).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Viewpoint {
    /// T as the complex number (re, im): T·v = (re·vx − im·vy, im·vx + re·vy).
    pub turn: (f64, f64),
    /// Where the robot may stand.
    pub area: Rect,
    /// σ of the robot position a hypothesis implies, m.
    pub sigma: f64,
}

/// Below this ball–flag distance the triangle's turn is ill-defined (|T| = d_f / d_bf), m.
const MIN_VIEWPOINT_RADIUS_M: f64 = 0.1;
/// Floor of a viewpoint's σ, m: a robot's body reaches a little past its centre.
const MIN_VIEWPOINT_SIGMA_M: f64 = 0.05;

impl Viewpoint {
    /// The σ of the robot a hypothesis implies: an error ε of the image's flag→ball
    /// vector (σ² `flag_ball_var`: both distances and their angle) turns T by ε / d_bf,
    /// which moves the robot, d_f away, by d_f / d_bf · ε; the flag distance's own
    /// error moves it along its ray.
    fn sigma(df: f64, radius: f64, flag_ball_var: f64, flag_var: f64) -> f64 {
        let amplification = df / radius;
        (amplification * amplification * flag_ball_var + flag_var)
            .sqrt()
            .max(MIN_VIEWPOINT_SIGMA_M)
    }

    /// z² of how far hypothesis `p` puts the robot off its area.
    #[inline]
    pub fn z2(&self, centre: Vec2, p: Vec2) -> f64 {
        let (dx, dy) = (p.x - centre.x, p.y - centre.y);
        let (re, im) = self.turn;
        let (x, y) = (centre.x + re * dx - im * dy, centre.y + im * dx + re * dy);
        let a = &self.area;
        let ex = (a.x_min - x).max(x - a.x_max).max(0.0);
        let ey = (a.y_min - y).max(y - a.y_max).max(0.0);
        (ex * ex + ey * ey) / (self.sigma * self.sigma)
    }
}

/// How a circle relation's σ follows the ball hypothesis. A hypothesis at distance D
/// from the flag implies the robot–ball–flag triangle of the image scaled by
/// k = D / d_bf, and so ball and flag distances k times the measured ones; the σ of
/// d_bf there is σ²(k) = fixed + k²·linear + k⁴·quadratic (fixed parts, parts
/// proportional to the distances, parts growing with their square). The likelihood
/// uses that σ with its normalization, so neither near nor far readings are favoured
/// for the σ the measured distances happen to give.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SigmaGrowth {
    pub fixed: f64,
    pub linear: f64,
    pub quadratic: f64,
}

/// Added to both distances of the scale k, so a hypothesis near the flag of a tiny
/// circle does not imply a robot at the flag, m.
const SCALE_EPS_M: f64 = 0.1;

impl SigmaGrowth {
    /// A σ that does not follow the hypothesis.
    pub fn constant(sigma: f64) -> Self {
        Self {
            fixed: sigma * sigma,
            linear: 0.0,
            quadratic: 0.0,
        }
    }

    /// σ² at the measured radius (k = 1).
    pub fn variance_at_measured(&self) -> f64 {
        (self.fixed + self.linear + self.quadratic).max(MIN_DISTANCE_SIGMA * MIN_DISTANCE_SIGMA)
    }

    /// σ² for a hypothesis `d` from the centre of a circle of radius `r`.
    #[inline]
    fn variance(&self, d: f64, r: f64) -> f64 {
        let k = (d + SCALE_EPS_M) / (r + SCALE_EPS_M);
        let k2 = k * k;
        (self.fixed + k2 * (self.linear + k2 * self.quadratic))
            .max(MIN_DISTANCE_SIGMA * MIN_DISTANCE_SIGMA)
    }
}

/// The cost of a hypothesis `p` for a circle locus: the robust cost of the robot it
/// implies standing off the carpet (`Viewpoint`), plus the robust Gaussian cost of its
/// distance to the circle under the σ it implies, plus the normalization ln σ
/// (relative to the σ at the measured radius).
#[inline]
fn circle_cost(
    centre: Vec2,
    radius: f64,
    growth: &SigmaGrowth,
    viewpoint: Option<&Viewpoint>,
    p: Vec2,
) -> f64 {
    let d = (p - centre).norm();
    let var = growth.variance(d, radius);
    robust_cost_z2((d - radius) * (d - radius) / var)
        + 0.5 * (var / growth.variance_at_measured()).ln()
        + viewpoint.map_or(0.0, |v| robust_cost_z2(v.z2(centre, p)))
}

/// Particles per block of `circle_costs`: four AVX2 vectors of f32.
const CIRCLE_LANES: usize = 32;

/// `circle_cost` for a whole particle set in f32 lanes (positions relative to the
/// centre, so f32 keeps sub-micrometre precision; z² and the log agree with the f64
/// cost to about 1e-5), compiled for AVX-512, AVX2 or the baseline, whichever the CPU
/// has.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn circle_costs(
    centre: Vec2,
    radius: f64,
    growth: &SigmaGrowth,
    viewpoint: Option<&Viewpoint>,
    xs: &[f64],
    ys: &[f64],
    log_w: &mut [f64],
) {
    const P: usize = CIRCLE_LANES;
    // Without a viewpoint the robot stays at the centre inside an unbounded area.
    let (re, im, area, inv_var) = viewpoint.map_or(
        (
            0.0,
            0.0,
            [
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
            ],
            0.0,
        ),
        |v| {
            let a = &v.area;
            (
                v.turn.0 as f32,
                v.turn.1 as f32,
                [
                    (a.x_min - centre.x) as f32,
                    (a.x_max - centre.x) as f32,
                    (a.y_min - centre.y) as f32,
                    (a.y_max - centre.y) as f32,
                ],
                (1.0 / (v.sigma * v.sigma)) as f32,
            )
        },
    );
    let r = radius as f32;
    let eps = SCALE_EPS_M as f32;
    let inv_scale = (1.0 / (radius + SCALE_EPS_M)) as f32;
    let (fixed, linear, quadratic) = (
        growth.fixed as f32,
        growth.linear as f32,
        growth.quadratic as f32,
    );
    let floor = (MIN_DISTANCE_SIGMA * MIN_DISTANCE_SIGMA) as f32;
    let inv_measured = (1.0 / growth.variance_at_measured()) as f32;
    let outlier = OUTLIER_Z2 as f32;
    for ((lw, bx), by) in log_w.chunks_mut(P).zip(xs.chunks(P)).zip(ys.chunks(P)) {
        // Padding lanes sit on the circle: they cost nothing and are not stored.
        let (mut dx, mut dy) = ([r; P], [0.0f32; P]);
        for (j, (&x, &y)) in bx.iter().zip(by).enumerate() {
            dx[j] = (x - centre.x) as f32;
            dy[j] = (y - centre.y) as f32;
        }
        let mut cost = [0.0f32; P];
        for j in 0..P {
            let d = (dx[j] * dx[j] + dy[j] * dy[j]).sqrt();
            let k = (d + eps) * inv_scale;
            let k2 = k * k;
            let var = (fixed + k2 * (linear + k2 * quadratic)).max(floor);
            let e = d - r;
            let z2 = (e * e / var).min(outlier);
            // The robot the hypothesis implies, relative to the centre.
            let (rx, ry) = (re * dx[j] - im * dy[j], im * dx[j] + re * dy[j]);
            let ex = (area[0] - rx).max(rx - area[1]).max(0.0);
            let ey = (area[2] - ry).max(ry - area[3]).max(0.0);
            let zv = ((ex * ex + ey * ey) * inv_var).min(outlier);
            cost[j] = 0.5 * (z2 + zv + ln_f32(var * inv_measured));
        }
        for (w, &c) in lw.iter_mut().zip(&cost) {
            *w -= f64::from(c);
        }
    }
}

/// A ball constraint with its likelihood σ (m).
#[derive(Debug, Clone, PartialEq)]
pub struct Relation {
    pub locus: Locus,
    /// σ of the distance to the locus; for a goal locus (whose vertices carry their
    /// own σ along and across their view rays) the mean σ along the rays; for an own
    /// ball percept (a Gaussian locus) the larger axis of its covariance. New
    /// particles on the relation are blurred with it (drawn from its own covariance
    /// on a Gaussian locus).
    pub sigma: f64,
}

impl Relation {
    /// Squared normalized error z² of a ball hypothesis: (δ/σ)² for points; for circles
    /// that plus the z² of the implied robot off the carpet (each capped at the outlier
    /// level);
    /// for the goal locus the Mahalanobis distance with σ along and across each
    /// vertex's view ray, because a wrong ball distance moves the ball along its ray
    /// (which may cross the locus or slide along it); for a Gaussian locus (an own
    /// ball percept) the Mahalanobis distance under its covariance.
    #[inline]
    pub fn z2(&self, p: Vec2) -> f64 {
        match &self.locus {
            Locus::Polyline(line) => line.mahalanobis2(p),
            Locus::Circle {
                centre,
                radius,
                growth,
                viewpoint,
            } => {
                // Each part capped at the outlier level, as `cost` weighs them.
                let d = (p - centre).norm();
                ((d - radius) * (d - radius) / growth.variance(d, *radius)).min(OUTLIER_Z2)
                    + viewpoint.map_or(0.0, |v| v.z2(*centre, p).min(OUTLIER_Z2))
            }
            Locus::Point(q) => ((p - q).norm() / self.sigma).powi(2),
            Locus::Gaussian(g) => g.z2(p),
        }
    }

    /// −log-likelihood of a ball hypothesis (up to a constant): the robust cost of its
    /// z², plus for a circle the normalization of the σ the hypothesis implies.
    #[inline]
    pub fn cost(&self, p: Vec2) -> f64 {
        match &self.locus {
            Locus::Circle {
                centre,
                radius,
                growth,
                viewpoint,
            } => circle_cost(*centre, *radius, growth, viewpoint.as_ref(), p),
            _ => robust_cost_z2(self.z2(p)),
        }
    }

    /// Subtracts the robust cost of this relation from `log_w[i]` for every ball
    /// hypothesis (`xs[i]`, `ys[i]`): `Relation::z2` for a whole particle set, the goal
    /// locus in f32 lanes for the widest vector unit the CPU has (`Polyline`).
    pub fn subtract_costs(&self, xs: &[f64], ys: &[f64], log_w: &mut [f64]) {
        match &self.locus {
            Locus::Polyline(line) => line.subtract_costs(xs, ys, log_w),
            // The locus chosen once, not per particle, so the loop vectorizes.
            Locus::Circle {
                centre,
                radius,
                growth,
                viewpoint,
            } => {
                circle_costs(*centre, *radius, growth, viewpoint.as_ref(), xs, ys, log_w);
            }
            Locus::Point(_) => {
                for ((lw, &x), &y) in log_w.iter_mut().zip(xs).zip(ys) {
                    *lw -= robust_cost_z2(self.z2(Vec2::new(x, y)));
                }
            }
            Locus::Gaussian(g) => g.subtract_costs(xs, ys, log_w),
        }
    }
}

impl Locus {
    /// Shortest distance from a ball hypothesis to the locus.
    pub fn distance(&self, p: Vec2) -> f64 {
        match self {
            Locus::Circle { centre, radius, .. } => ((p - centre).norm() - radius).abs(),
            Locus::Polyline(line) => line.distance(p),
            Locus::Point(q) | Locus::Gaussian(GaussianLocus { mean: q, .. }) => (p - q).norm(),
        }
    }
}

/// The ball–flag distance from one image (law of cosines) and how its σ follows the
/// hypothesis: error propagation of the ball distance, the flag distance (measured, or
/// derived from the flag's width, whose σ grows with its square) and the ball–flag
/// angle at the distances the hypothesis implies (see `SigmaGrowth`).
pub fn flag_ball_relation(
    map: &FieldMap,
    flag: &FlagPercept,
    ball: &BallPercept,
    sensors: &SensorModel,
) -> Relation {
    let landmark = &map.landmarks[flag.landmark];
    let centre = landmark.pos();
    let (db, df) = (ball.distance, flag.distance);
    let dbeta = normalize_angle(ball.bearing - flag.bearing());
    let radius = (db * db + df * df - 2.0 * db * df * dbeta.cos())
        .max(0.0)
        .sqrt();
    // ∂d_bf / ∂(d_b, d_f, Δβ); at a degenerate circle (ball in front of the flag) the
    // distance partials are taken as 1.
    let r = radius.max(1e-3);
    let (jb, jf, ja) = (
        (db - df * dbeta.cos()) / r,
        (df - db * dbeta.cos()) / r,
        db * df * dbeta.sin() / r,
    );
    let (ball_linear, ball_quadratic) = sensors.ball_distance_sigma_parts(db, ball.width_derived);
    let (flag_linear, flag_quadratic) =
        sensors.flag_distance_sigma_parts(df, landmark.radius, flag.width_derived);
    let growth = SigmaGrowth {
        fixed: 0.0,
        linear: (jb * ball_linear).powi(2)
            + (jf * flag_linear).powi(2)
            + (ja * sensors.flag_ball.angle_sigma_rad).powi(2),
        quadratic: (jb * ball_quadratic).powi(2) + (jf * flag_quadratic).powi(2),
    };
    let sigma = growth.variance_at_measured().sqrt();
    // The turn T = (−f) / (b − f), flag→robot over flag→ball, with the flag f and the
    // ball b as complex numbers in the robot's frame turned so the flag lies on its x
    // axis (a turn of both leaves T as it is): f = d_f, b = d_b·e^{iΔβ}, |b − f| the
    // radius.
    let viewpoint = (radius >= MIN_VIEWPOINT_RADIUS_M).then(|| {
        let fb = Vec2::new(db * dbeta.cos() - df, db * dbeta.sin());
        let n2 = radius * radius;
        let (re, im) = (-df * fb.x / n2, df * fb.y / n2);
        let flag_var = flag_linear.powi(2) + flag_quadratic.powi(2);
        let ball_var = ball_linear.powi(2) + ball_quadratic.powi(2);
        let angle_var = (db * sensors.flag_ball.angle_sigma_rad).powi(2);
        Viewpoint {
            turn: (re, im),
            area: map.carpet,
            sigma: Viewpoint::sigma(df, radius, ball_var + flag_var + angle_var, flag_var),
        }
    });
    Relation {
        locus: Locus::Circle {
            centre,
            radius,
            growth,
            viewpoint,
        },
        sigma,
    }
}

/// Circle through both posts on which a robot sees them `gamma` apart, on the side of
/// the chord from which the right post appears to the right (smaller bearing).
/// Returns (centre, radius).
pub fn inscribed_circle(left: Vec2, right: Vec2, gamma: f64) -> (Vec2, f64) {
    let chord = left - right;
    let c = chord.norm();
    let e = chord / c;
    let n = Vec2::new(-e.y, e.x);
    let mid = 0.5 * (left + right);
    let radius = c / (2.0 * gamma.sin().abs());
    (mid + n * (c / (2.0 * gamma.tan())), radius)
}

/// Robot positions consistent with seeing the posts at these bearings: `count` points
/// of the inscribed circle's valid arc, evenly spaced from the left post to the right
/// post (counter-clockwise about the centre), ends excluded. The tests' reference for
/// `inscribed_arc_point`.
#[cfg(test)]
fn inscribed_arc(left: Vec2, right: Vec2, gamma: f64, count: usize) -> Vec<Vec2> {
    (1..=count)
        .map(|i| inscribed_arc_point(left, right, gamma, i, count))
        .collect()
}

/// Point `i` (1..=count) of `inscribed_arc`, without building the others.
pub fn inscribed_arc_point(left: Vec2, right: Vec2, gamma: f64, i: usize, count: usize) -> Vec2 {
    let (centre, radius, a_left, span) = arc_parameters(left, right, gamma);
    let a = a_left + span * i as f64 / (count + 1) as f64;
    centre + radius * Vec2::new(a.cos(), a.sin())
}

/// (centre, radius, angle of the left post about the centre, counter-clockwise span of
/// the valid arc).
fn arc_parameters(left: Vec2, right: Vec2, gamma: f64) -> (Vec2, f64, f64, f64) {
    let (centre, radius) = inscribed_circle(left, right, gamma);
    let a_right = (right - centre).y.atan2((right - centre).x);
    let a_left = (left - centre).y.atan2((left - centre).x);
    let span = (a_right - a_left).rem_euclid(std::f64::consts::TAU);
    (centre, radius, a_left, span)
}

/// Samples used to find the parts of the arc that lie on the carpet.
const ARC_SCAN_SAMPLES: usize = 512;

/// Up to `count` points of the valid arc where the robot stands on (or within `margin`
/// of) the carpet, evenly spread over those parts. A `None` separates two parts.
pub fn inscribed_arc_on(
    left: Vec2,
    right: Vec2,
    gamma: f64,
    count: usize,
    carpet: &Rect,
    margin: f64,
) -> Vec<Option<Vec2>> {
    let (centre, _radius, _a_left, span) = arc_parameters(left, right, gamma);
    let step = span / (ARC_SCAN_SAMPLES + 1) as f64;
    let (s, c) = step.sin_cos();
    // Rotate the centre→left-post vector step by step (no trigonometry per sample).
    let mut v = left - centre;
    let mut inside: Vec<(usize, Vec2)> = Vec::with_capacity(ARC_SCAN_SAMPLES);
    for i in 1..=ARC_SCAN_SAMPLES {
        v = Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y);
        let p = centre + v;
        if on_carpet(carpet, p, margin) {
            inside.push((i, p));
        }
    }
    if inside.is_empty() || count == 0 {
        return Vec::new();
    }
    let n = inside.len();
    let picks = count.min(n);
    let stride = n.div_ceil(picks);
    let mut out = Vec::with_capacity(picks + 4);
    let mut last_index: Option<usize> = None;
    for j in 0..picks {
        let k = if picks == 1 {
            0
        } else {
            j * (n - 1) / (picks - 1)
        };
        let (i, p) = inside[k];
        if let Some(prev) = last_index
            && i - prev > stride + 1
        {
            out.push(None);
        }
        out.push(Some(p));
        last_index = Some(i);
    }
    out
}

/// The heading a robot at `p` must have to see `post` at `bearing`.
pub fn heading_from_post(p: Vec2, post: Vec2, bearing: f64) -> f64 {
    let d = post - p;
    normalize_angle(d.y.atan2(d.x) - bearing)
}

/// How far past the carpet's edge a goal locus keeps a vertex's robot, m: none, a robot
/// off the carpet saw nothing (0.3 m left more ambiguous placements on a wrong mode;
/// README, placements).
const GOAL_ROBOT_MARGIN_M: f64 = 0.0;
/// How far past the carpet's edge a goal locus keeps a vertex's ball, m.
const GOAL_BALL_MARGIN_M: f64 = 0.3;

/// The goal+ball relation: the spiral-like locus of the ball as the robot sweeps the
/// inscribed arc of the two posts, each vertex with the σ along and across its view
/// ray that the percepts' errors give there by propagation (ball distance at the
/// measured distance, ball–post angle, one edge σ per post). `None` unless both posts
/// were seen.
pub fn goal_ball_relation(
    map: &FieldMap,
    goal: &GoalPercept,
    ball: &BallPercept,
    sensors: &SensorModel,
) -> Option<Relation> {
    let (bl, br) = (goal.left_post_bearing?, goal.right_post_bearing?);
    let g = &map.goals[goal.goal];
    let (left, right) = (g.left(), g.right());
    let gamma = normalize_angle(bl - br);
    if gamma <= 1e-4 {
        return None;
    }
    let carpet = &map.carpet;
    let arc = inscribed_arc_on(
        left,
        right,
        gamma,
        GOAL_LOCUS_VERTICES,
        carpet,
        GOAL_ROBOT_MARGIN_M,
    );
    let sigmas = [
        sensors.ball_distance_sigma(ball.distance, ball.width_derived),
        sensors.goal_ball.angle_sigma_rad,
        sensors.edge_sigma(),
        sensors.edge_sigma(),
    ];
    // Along the rays never below the relation's measured σ (Table 1's ball–goal
    // distance σ): the propagated σ alone, small at short range, let the wrong
    // crossing of Experiment B win in 4 of seeds 1–20.
    let along_floor = sensors.goal_ball.distance_sigma_m.max(MIN_DISTANCE_SIGMA);
    let mut line = Polyline::default();
    for p in arc {
        let Some(p) = p else {
            // A gap between two parts of the arc on the carpet.
            let (x, y) = (line.xs.last().copied(), line.ys.last().copied());
            line.xs.push(x.unwrap_or(0.0));
            line.ys.push(y.unwrap_or(0.0));
            line.ux.push(1.0);
            line.uy.push(0.0);
            line.along.push(1.0);
            line.across.push(1.0);
            line.valid.push(false);
            continue;
        };
        let theta = circular_mean2(
            heading_from_post(p, left, bl),
            heading_from_post(p, right, br),
        );
        let b = Pose2::new(p.x, p.y, theta).to_field(Vec2::new(
            ball.distance * ball.bearing.cos(),
            ball.distance * ball.bearing.sin(),
        ));
        line.xs.push(b.x);
        line.ys.push(b.y);
        let (sin, cos) = (theta + ball.bearing).sin_cos();
        let (u, u_perp) = (Vec2::new(cos, sin), Vec2::new(-sin, cos));
        line.ux.push(cos);
        line.uy.push(sin);
        line.valid.push(
            on_carpet(carpet, p, GOAL_ROBOT_MARGIN_M) && on_carpet(carpet, b, GOAL_BALL_MARGIN_M),
        );
        // How the ball point moves per unit error of each percept: the ball distance
        // (along the ray), the ball's bearing against the posts (across it), and each
        // post's bearing, which changes the angle γ between the posts (the robot
        // leaves its arc the least way, along ∇γ) and the heading read from them.
        let grad = |q: Vec2| {
            let d = q - p;
            Vec2::new(d.y, -d.x) / d.norm_squared().max(1e-6)
        };
        let (gl, gr) = (grad(left), grad(right));
        let grad_gamma = gl - gr;
        let step = grad_gamma / grad_gamma.norm_squared().max(1e-9);
        let heading = 0.5 * (gl + gr);
        let post_move = |dp: Vec2| dp + u_perp * (ball.distance * (heading.dot(&dp) - 0.5));
        let moves = [u, u_perp * ball.distance, post_move(step), post_move(-step)];
        let var = |dir: Vec2| {
            moves
                .iter()
                .zip(&sigmas)
                .map(|(m, s)| (m.dot(&dir) * s).powi(2))
                .sum::<f64>()
        };
        line.along.push(var(u).sqrt().max(along_floor));
        line.across.push(var(u_perp).sqrt().max(MIN_LATERAL_SIGMA));
    }
    line.prepare_metric();
    // The σ new particles on this locus are blurred with: the mean along the rays.
    let valid = line.valid.iter().filter(|v| **v).count().max(1) as f64;
    let sigma = line
        .along
        .iter()
        .zip(&line.valid)
        .filter(|(_, ok)| **ok)
        .map(|(s, _)| s)
        .sum::<f64>()
        / valid;
    Some(Relation {
        locus: Locus::Polyline(Box::new(line)),
        sigma,
    })
}

/// A localized robot's own ball percept as a point relation with the full 2-D
/// covariance of the ball point it implies: the percept's distance error along the
/// view ray and its bearing error across it (times the distance), plus the pose
/// covariance `pose_cov` (x, y, θ) carried through b = p + R(θ)·percept, whose θ moves
/// the point across the ray by the distance. A ball 2 m away is known to ~5 cm across
/// the ray and ~15 cm along it; robots seeing it from different sides pin it where
/// one round σ could not. The locus is a Gaussian with that covariance (its smaller
/// axis floored at the goal locus's least σ across a ray), new particles on it drawn
/// from it; the relation's σ is the larger axis.
pub fn own_ball_relation(
    pose: &Pose2,
    pose_cov: &Matrix3<f64>,
    ball: &BallPercept,
    sensors: &SensorModel,
) -> Relation {
    let point = pose.to_field(Vec2::new(
        ball.distance * ball.bearing.cos(),
        ball.distance * ball.bearing.sin(),
    ));
    let (sin, cos) = (pose.theta + ball.bearing).sin_cos();
    let (u, n) = (Vec2::new(cos, sin), Vec2::new(-sin, cos));
    let radial = sensors.ball_distance_sigma(ball.distance, ball.width_derived);
    let lateral = ball.distance * sensors.ball.angle_sigma_rad;
    // ∂b/∂(x, y, θ) = [I | d·n].
    let jacobian = Matrix2x3::new(1.0, 0.0, ball.distance * n.x, 0.0, 1.0, ball.distance * n.y);
    let percept = u * u.transpose() * radial.powi(2) + n * n.transpose() * lateral.powi(2);
    let pose_part = jacobian * pose_cov * jacobian.transpose();
    let cov = 0.5 * (pose_part + pose_part.transpose()) + percept;
    let (major, minor, axis) = principal_axes(&cov);
    Relation {
        locus: Locus::Gaussian(GaussianLocus {
            mean: point,
            axis,
            along: major,
            // Floored as a goal locus's σ across its ray.
            across: minor.max(MIN_LATERAL_SIGMA),
        }),
        sigma: major,
    }
}

fn on_carpet(carpet: &Rect, p: Vec2, margin: f64) -> bool {
    p.x >= carpet.x_min - margin
        && p.x <= carpet.x_max + margin
        && p.y >= carpet.y_min - margin
        && p.y <= carpet.y_max + margin
}

fn circular_mean2(a: f64, b: f64) -> f64 {
    normalize_angle(a + 0.5 * normalize_angle(b - a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ball::locus_metric::segment_distance;
    use locus_field::presets::four_legged_2005;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The own-ball relation's z² is 1 at one σ along the view ray (the distance's,
    /// with the pose's) and at one σ across it (bearing and heading times the
    /// distance, with the pose's) for a pose whose covariance is round and has no
    /// x/y–θ correlation; for the whole particle set as for one point.
    #[test]
    fn own_ball_relation_has_its_own_sigma_along_and_across_the_view_ray() {
        let sm = SensorModel::default();
        let pose = Pose2::new(-1.0, 0.5, 0.4);
        let ball_at = Vec2::new(1.0, 1.2);
        let (sigma_xy, sigma_theta) = (0.03, 0.02);
        let cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(
            sigma_xy * sigma_xy,
            sigma_xy * sigma_xy,
            sigma_theta * sigma_theta,
        ));
        let r = own_ball_relation(&pose, &cov, &exact_ball(&pose, ball_at), &sm);
        let ray = ball_at - pose.position();
        let d = ray.norm();
        let u = ray / d;
        let normal = Vec2::new(-u.y, u.x);
        let along = sm.ball_distance_sigma(d, false).hypot(sigma_xy);
        let across = (d * sm.ball.angle_sigma_rad.hypot(sigma_theta)).hypot(sigma_xy);
        assert!(across < 0.5 * along, "across {across} along {along}");
        let points = [
            (ball_at, 0.0),
            (ball_at + u * along, 1.0),
            (ball_at - normal * across, 1.0),
            (ball_at + u * (2.0 * along) + normal * (2.0 * across), 8.0),
            // Beyond the outlier cap: the cost stays flat there.
            (ball_at - u * (5.0 * along), 25.0),
        ];
        for (p, z2) in points {
            assert!((r.z2(p) - z2).abs() < 1e-6, "{p:?}: {} vs {z2}", r.z2(p));
        }
        let (xs, ys): (Vec<f64>, Vec<f64>) = points.iter().map(|(p, _)| (p.x, p.y)).unzip();
        let mut log_w = vec![0.0; xs.len()];
        r.subtract_costs(&xs, &ys, &mut log_w);
        for ((_, z2), lw) in points.iter().zip(&log_w) {
            let cost = 0.5 * z2.min(OUTLIER_Z2);
            assert!((lw + cost).abs() < 1e-4, "{lw} vs {}", -cost);
        }
    }

    /// A ball distance read from the ball's width has Table 1's σ at 1.5 m and a far
    /// larger one at 4 m (it grows with d²): the same miss along the ray costs less.
    #[test]
    fn a_ball_distance_read_from_the_width_counts_for_less_far_away() {
        let sm = SensorModel::default();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let cov = Matrix3::from_diagonal_element(1e-6);
        for d in [1.5, 4.0] {
            let ball_at = Vec2::new(d, 0.0);
            let measured = exact_ball(&pose, ball_at);
            let from_width = BallPercept {
                width_derived: true,
                ..measured
            };
            let miss = ball_at + Vec2::new(0.2, 0.0);
            let a = own_ball_relation(&pose, &cov, &measured, &sm).z2(miss);
            let b = own_ball_relation(&pose, &cov, &from_width, &sm).z2(miss);
            if d < 2.0 {
                assert!((a - b).abs() < 1e-6 * a, "at {d} m: {a} vs {b}");
            } else {
                assert!(b < 0.5 * a, "at {d} m: {a} vs {b}");
            }
        }
    }

    /// A pose known well across the view ray but not along the field's x axis: the
    /// relation's z² is the Mahalanobis distance under the propagated covariance
    /// (computed here by inverting it), axes not aligned with the ray.
    #[test]
    fn own_ball_relation_carries_a_correlated_pose_covariance() {
        let sm = SensorModel::default();
        let pose = Pose2::new(0.3, -0.8, 1.1);
        let ball_at = Vec2::new(1.4, 0.6);
        let pose_cov = Matrix3::new(0.04, 0.01, 0.004, 0.01, 0.01, 0.001, 0.004, 0.001, 0.003);
        let r = own_ball_relation(&pose, &pose_cov, &exact_ball(&pose, ball_at), &sm);
        let ray = ball_at - pose.position();
        let d = ray.norm();
        let (u, n) = (ray / d, Vec2::new(-ray.y, ray.x) / d);
        // b = p + d·u(θ): dx, dy move it as themselves, dθ by d along n.
        let j = Matrix2x3::new(1.0, 0.0, d * n.x, 0.0, 1.0, d * n.y);
        let cov = j * pose_cov * j.transpose()
            + u * u.transpose() * sm.ball_distance_sigma(d, false).powi(2)
            + n * n.transpose() * (d * sm.ball.angle_sigma_rad).powi(2);
        let info = cov.try_inverse().expect("positive definite");
        for offset in [
            Vec2::new(0.1, 0.0),
            Vec2::new(0.0, 0.1),
            Vec2::new(-0.07, 0.05),
        ] {
            let expected = (offset.transpose() * info * offset)[(0, 0)];
            let got = r.z2(ball_at + offset);
            assert!(
                (got - expected).abs() < 1e-6 * expected.max(1.0),
                "{offset:?}: {got} vs {expected}"
            );
        }
    }

    fn exact_ball(pose: &Pose2, ball: Vec2) -> BallPercept {
        let r = pose.to_robot(ball);
        BallPercept {
            bearing: r.y.atan2(r.x),
            distance: r.norm(),
            width_derived: false,
        }
    }

    fn exact_flag(map: &FieldMap, pose: &Pose2, landmark: usize) -> FlagPercept {
        FlagPercept::seen_from(map, pose, landmark).expect("outside the beacon")
    }

    /// A robot at a random pose on the field lines, a random ball, a random beacon,
    /// and their flag relation from exact percepts.
    fn random_flag_relation(
        rng: &mut StdRng,
        map: &FieldMap,
        sensors: &SensorModel,
    ) -> (Pose2, Vec2, Relation) {
        let pose = random_pose(rng, map);
        let ball = Vec2::new(rng.random_range(-2.5..2.5), rng.random_range(-1.7..1.7));
        let lm = rng.random_range(0..map.landmarks.len());
        let rel = flag_ball_relation(
            map,
            &exact_flag(map, &pose, lm),
            &exact_ball(&pose, ball),
            sensors,
        );
        (pose, ball, rel)
    }

    fn random_pose(rng: &mut StdRng, map: &FieldMap) -> Pose2 {
        let c = &map.field_lines;
        Pose2::new(
            rng.random_range(c.x_min..c.x_max),
            rng.random_range(c.y_min..c.y_max),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        )
    }

    /// The viewpoint turns a ball hypothesis into the robot that would have seen it:
    /// at the true ball, the true robot; halfway round the circle, mirrored through
    /// the flag (a beacon on the side line puts that robot off the carpet, so the
    /// hypothesis there costs an outlier's worth while the circle alone would not
    /// tell the two apart).
    #[test]
    fn flag_viewpoint_puts_the_robot_where_it_stood_and_penalizes_the_far_arc() {
        let map = four_legged_2005();
        let sensors = SensorModel::default();
        let mut rng = StdRng::seed_from_u64(11);
        let mut penalized = 0;
        for _ in 0..300 {
            let (pose, ball, rel) = random_flag_relation(&mut rng, &map, &sensors);
            let Locus::Circle {
                centre,
                viewpoint: Some(v),
                ..
            } = rel.locus
            else {
                continue;
            };
            let (re, im) = v.turn;
            let d = ball - centre;
            let robot = centre + Vec2::new(re * d.x - im * d.y, im * d.x + re * d.y);
            assert!(
                (robot - pose.position()).norm() < 1e-6,
                "{robot:?} vs {:?}",
                pose.position()
            );
            assert!(
                v.z2(centre, ball) < 1e-12,
                "the true robot is on the carpet"
            );
            // The ball mirrored through the flag puts the robot mirrored too: beyond
            // the side line by as much as it stood inside.
            let mirrored = centre - d;
            let off = (centre - (pose.position() - centre)).y.abs() - map.carpet.y_max;
            if off > 3.0 * v.sigma {
                penalized += 1;
                assert!(rel.cost(mirrored) > rel.cost(ball) + 4.0);
            }
        }
        assert!(penalized > 100, "{penalized} far-arc hypotheses checked");
    }

    #[test]
    fn flag_circle_passes_through_the_true_ball() {
        let map = four_legged_2005();
        let sensors = SensorModel::default();
        let mut rng = StdRng::seed_from_u64(7);
        for _ in 0..500 {
            let (_, ball, rel) = random_flag_relation(&mut rng, &map, &sensors);
            assert!(rel.locus.distance(ball) < 1e-9, "{rel:?}");
            assert!(rel.sigma >= MIN_DISTANCE_SIGMA);
        }
    }

    #[test]
    fn inscribed_arc_sees_the_posts_at_gamma() {
        let map = four_legged_2005();
        let g = &map.goals[0];
        for gamma in [0.1, 0.5, 1.2, 2.0] {
            for p in inscribed_arc(g.left(), g.right(), gamma, 20) {
                let pose = Pose2::new(p.x, p.y, 0.0);
                let seen = normalize_angle(pose.bearing_to(g.left()) - pose.bearing_to(g.right()));
                assert!(
                    (seen - gamma).abs() < 1e-9,
                    "gamma {gamma} seen {seen} at {p:?}"
                );
            }
        }
    }

    #[test]
    fn goal_locus_passes_through_the_true_ball() {
        let map = four_legged_2005();
        let sensors = SensorModel::default();
        let mut rng = StdRng::seed_from_u64(11);
        let mut checked = 0;
        while checked < 300 {
            let pose = random_pose(&mut rng, &map);
            let gi = rng.random_range(0..2);
            let g = &map.goals[gi];
            let (bl, br) = (pose.bearing_to(g.left()), pose.bearing_to(g.right()));
            // Only poses in front of the goal see its posts left-of-right.
            if normalize_angle(bl - br) <= 0.05 {
                continue;
            }
            let ball = Vec2::new(rng.random_range(-2.5..2.5), rng.random_range(-1.7..1.7));
            let percept = GoalPercept {
                goal: gi,
                left_post_bearing: Some(bl),
                right_post_bearing: Some(br),
            };
            let rel = goal_ball_relation(&map, &percept, &exact_ball(&pose, ball), &sensors)
                .expect("both posts seen");
            let Locus::Polyline(line) = &rel.locus else {
                panic!("goal locus is a polyline")
            };
            // The true robot lies on the arc between two samples; the locus passes
            // within the chord error of the true ball.
            let d = rel.locus.distance(ball);
            let spacing = (0..line.xs.len() - 1)
                .filter(|&i| line.valid[i] && line.valid[i + 1])
                .map(|i| (line.xs[i + 1] - line.xs[i]).hypot(line.ys[i + 1] - line.ys[i]))
                .fold(0.0, f64::max);
            assert!(
                d <= 0.05 * spacing + 1e-3,
                "δ {d} with vertex spacing {spacing}"
            );
            assert!(spacing < 0.4, "vertex spacing {spacing}");
            checked += 1;
        }
    }

    #[test]
    fn polyline_distance_agrees_with_brute_force() {
        let map = four_legged_2005();
        let sensors = SensorModel::default();
        let pose = Pose2::new(1.0, 0.3, 0.2);
        let g = &map.goals[0];
        let percept = GoalPercept {
            goal: 0,
            left_post_bearing: Some(pose.bearing_to(g.left())),
            right_post_bearing: Some(pose.bearing_to(g.right())),
        };
        let ball = exact_ball(&pose, Vec2::new(1.8, -0.4));
        let rel = goal_ball_relation(&map, &percept, &ball, &sensors).unwrap();
        let Locus::Polyline(line) = &rel.locus else {
            panic!()
        };
        let mut rng = StdRng::seed_from_u64(3);
        for _ in 0..2000 {
            let p = Vec2::new(rng.random_range(-3.0..3.0), rng.random_range(-2.0..2.0));
            let brute = (0..line.xs.len() - 1)
                .filter(|&i| line.valid[i] && line.valid[i + 1])
                .map(|i| {
                    segment_distance(
                        p,
                        Vec2::new(line.xs[i], line.ys[i]),
                        Vec2::new(line.xs[i + 1], line.ys[i + 1]),
                    )
                })
                .fold(f64::INFINITY, f64::min);
            let fast = line.distance(p);
            // Exact unless another piece of the curve is within one vertex spacing.
            assert!(fast >= brute - 1e-12);
            assert!(fast - brute < 0.02, "fast {fast} brute {brute} at {p:?}");
        }
    }

    #[test]
    fn mahalanobis_distance_agrees_with_fine_sampling() {
        let map = four_legged_2005();
        let sensors = SensorModel::default();
        let pose = Pose2::new(0.8, -0.2, 0.2);
        let g = &map.goals[0];
        let percept = GoalPercept {
            goal: 0,
            left_post_bearing: Some(pose.bearing_to(g.left())),
            right_post_bearing: Some(pose.bearing_to(g.right())),
        };
        let truth = Vec2::new(1.8, 0.3);
        let rel = goal_ball_relation(&map, &percept, &exact_ball(&pose, truth), &sensors).unwrap();
        assert!(rel.z2(truth) < 0.01, "z² at the truth {}", rel.z2(truth));
        // A ball 0.175 m farther along the view ray is one σ off, not many.
        let ray = (truth - pose.position()).normalize();
        let along = rel.z2(truth + ray * rel.sigma);
        assert!((0.5..=1.1).contains(&along), "z² along the ray {along}");
        let Locus::Polyline(line) = &rel.locus else {
            panic!()
        };
        let mut rng = StdRng::seed_from_u64(4);
        for _ in 0..300 {
            let p = Vec2::new(rng.random_range(0.5..3.0), rng.random_range(-1.0..1.5));
            // Brute force: every vertex's metric on its segments, finely sampled.
            let mut brute = f64::INFINITY;
            for i in 0..line.xs.len() {
                if !line.valid[i] {
                    continue;
                }
                let (ev, _) = (p - Vec2::new(line.xs[i], line.ys[i]), ());
                let a = ev.x * line.ux[i] + ev.y * line.uy[i];
                let c = ev.x * line.uy[i] - ev.y * line.ux[i];
                brute = brute.min((a / line.along[i]).powi(2) + (c / line.across[i]).powi(2));
                let j = i + 1;
                if j >= line.xs.len() || !line.valid[j] {
                    continue;
                }
                for k in 0..=200 {
                    let t = k as f64 / 200.0;
                    let q = Vec2::new(
                        line.xs[i] + t * (line.xs[j] - line.xs[i]),
                        line.ys[i] + t * (line.ys[j] - line.ys[i]),
                    );
                    let e = p - q;
                    let a = e.x * line.ux[i] + e.y * line.uy[i];
                    let c = e.x * line.uy[i] - e.y * line.ux[i];
                    brute = brute.min((a / line.along[i]).powi(2) + (c / line.across[i]).powi(2));
                }
            }
            let fast = rel.z2(p);
            // Sampling only approximates the true minimum from above.
            assert!(
                fast >= brute * (1.0 - 1e-3) - 2e-3,
                "fast {fast} brute {brute}"
            );
            // Every vertex and segment is searched: never above any sample.
            assert!(
                fast <= brute + 1e-9 * (1.0 + brute),
                "fast {fast} brute {brute} at {p:?}"
            );
        }
    }

    #[test]
    fn circle_and_point_distances() {
        let c = Locus::Circle {
            centre: Vec2::new(1.0, 1.0),
            radius: 0.5,
            growth: SigmaGrowth::constant(0.1),
            viewpoint: None,
        };
        assert!((c.distance(Vec2::new(1.0, 2.0)) - 0.5).abs() < 1e-12);
        assert!((c.distance(Vec2::new(1.0, 1.0)) - 0.5).abs() < 1e-12);
        assert!((Locus::Point(Vec2::zeros()).distance(Vec2::new(3.0, 4.0)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn a_far_beacon_gives_a_wider_relation_than_a_near_one() {
        // The same ball–beacon geometry seen from 1.5 m and from 3.9 m: with the
        // distance derived from the width, σ of d_bf grows about with d².
        let map = four_legged_2005();
        let beacon = map.landmarks[0].pos();
        let sm = SensorModel::default();
        let sigma_at = |range: f64| {
            let pose = Pose2::new(beacon.x, beacon.y - range, std::f64::consts::FRAC_PI_2);
            let ball = Vec2::new(beacon.x + 0.4, beacon.y - 0.5);
            let rel = flag_ball_relation(
                &map,
                &exact_flag(&map, &pose, 0),
                &exact_ball(&pose, ball),
                &sm,
            );
            let Locus::Circle { radius, .. } = rel.locus else {
                panic!("a flag relation is a circle")
            };
            assert!((radius - (ball - beacon).norm()).abs() < 1e-9);
            rel.sigma
        };
        let (near, far) = (sigma_at(1.5), sigma_at(3.9));
        assert!(far > 3.0 * near, "σ near {near:.3} m, far {far:.3} m");
    }

    #[test]
    fn circle_costs_for_a_particle_set_match_single_points() {
        let map = four_legged_2005();
        let pose = Pose2::new(-1.0, -1.2, 1.2);
        let rel = flag_ball_relation(
            &map,
            &exact_flag(&map, &pose, 1),
            &exact_ball(&pose, Vec2::new(0.2, 0.4)),
            &SensorModel::default(),
        );
        let mut rng = StdRng::seed_from_u64(5);
        let n = 203;
        let xs: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
        let ys: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut log_w = vec![0.0; n];
        rel.subtract_costs(&xs, &ys, &mut log_w);
        for i in 0..n {
            let single = rel.cost(Vec2::new(xs[i], ys[i]));
            assert!(
                (log_w[i] + single).abs() < 1e-5,
                "{} vs {single}",
                -log_w[i]
            );
        }
    }
}
