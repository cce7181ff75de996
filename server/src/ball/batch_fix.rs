//! A batch fix of the ball from a short window of images: the ball and the pose of
//! every robot that saw it solved together (Gauss–Newton with Levenberg damping) from
//! the raw percepts, each robot keeping one pose over its images (linked by odometry).
//!
//! Why: a percept relation eliminates the robot's pose in every image anew, and those
//! per-image nuisance poses cost about a factor two against the batch maximum-likelihood
//! fix of the same frames (README, "Placements"). A robot that stands, or walks by known
//! odometry, has one pose over a second of images; solving for it once recovers what
//! the relations lose. The particle filter stays what finds the modes (two crossings,
//! a kick, a kidnapped robot); this fix only refines a mode it has found, and its
//! covariance is the inverse Gauss–Newton Hessian, long along loci that meet at a
//! shallow angle.
//!
//! The ball lies still over the window, rolls to a stop at the ball model's
//! deceleration, or lies still until a kick within the window and rolls after it,
//! whichever the images support (the session fixes only a ball the
//! filter has slow, and a bad fit shows in the χ², which the session checks). The noise model is the
//! server's `[sensor_model]`: an edge's own σ is the camera's edge σ, the rest of a
//! kind's bearing σ (Table 1's) the image's common offset, and the image's distances
//! share one scale; residuals are whitened per image with D + g·gᵀ. A distance's σ is
//! taken at the measured distance: at the hypothesis' distance, without the
//! normalizer, the fix would drift to where the σ are largest (tried on the offline
//! placements with the calibrated camera model, started at the true ball: median
//! 0.12 against 0.06 m).

use crate::frame::{BallPercept, FlagPercept, GoalPercept};
use locus_field::geometry::{Pose2, Rect, Vec2, normalize_angle};
use locus_field::map::FieldMap;
use locus_field::params::check_non_negative;
use locus_field::sensor_model::{MIN_DISTANCE_SIGMA, SensorModel};
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3};
use serde::{Deserialize, Serialize};

/// Batch-fix settings (`[ball_fix]` in the server config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatchFixParams {
    /// On: the filter's modes are refined. A fix of three robots × 30 images costs
    /// 0.14 ms standing, 0.28 ms walking (criterion); 100 fields of five walking
    /// robots at 30 Hz pay about 10 µs of CPU per frame for it (README, "Placements").
    pub enabled: bool,
    /// Images up to this much older than the newest one take part, s.
    pub window_s: f64,
    /// Most images kept per robot (the newest).
    pub max_images_per_robot: usize,
    /// A new fix at most this often (capture time), s; in between, the last one
    /// stands, unless the filter's dominant mode moved to one it never saw.
    pub interval_s: f64,
    /// While the window is full and each new dominant fix lands within its 1σ of the
    /// last one carried on, with as many modes, the interval doubles up to this, s:
    /// such a fix adds little the last one lacked, and the steady fix cost ~20 µs of
    /// CPU per frame at 100 fields × 5 walking robots × 30 Hz. Any change (a mode moving away, a fix not
    /// used or beyond 1σ, a kick) goes back to `interval_s`. 0.4 s cost the match's
    /// p90 (0.28 → 0.31 m, README); at most `window_s`, so every image takes part in
    /// some fix; at or below `interval_s`: never longer.
    pub max_interval_s: f64,
    /// σ of the image's common relative distance scale.
    pub distance_common_sigma: f64,
    /// A fix whose χ² per degree of freedom exceeds this is not used (a ball kicked
    /// in a way the kicked fit does not follow, a kidnapped robot: the window no
    /// longer holds one ball path and fixed poses).
    pub max_chi2_per_dof: f64,
    /// A fix further than this from the mode it started at (beyond the mode's 3σ) is
    /// another mode's, not this one's — unless it is as near the last fix, which the
    /// filter's mode lags behind — m; and a fix wider than this is not used.
    pub max_shift_m: f64,
    /// The fix refines a ball the filter has at most this fast, m/s (a fast rival
    /// cluster away from where the ball was does not count): a fast ball's
    /// window spans a kick and few images of it in one place, and the filter's Kalman
    /// track did better there (rolling-ball test, 1.1–1.6 m/s: 0.042 m with the fix
    /// against 0.022 m without).
    pub max_speed_mps: f64,
    /// Most robots in one fix (those that saw the ball last): the solve's cost grows
    /// with the cube of the unknowns.
    pub max_robots: usize,
    /// The fix also starts from a grid over the carpet at most this often (capture
    /// time), s, when no robot in it knows where it stands by itself (a pose prior,
    /// or an image with two landmarks): two robots' loci that cross
    /// twice leave two balls, and the filter may hold only one. Minima it lacks become
    /// modes, each mode weighted by its fix's evidence. 0: never.
    pub search_interval_s: f64,
    /// A window that spans a kick is also solved as a ball lying still until the
    /// kick and rolling after it (the kick at several times), when the newest
    /// percepts put the ball away from the still fix or the still fit is poor; the
    /// kicked fix is taken when its χ² is clearly lower (`KICK_CHI2`). Without it a
    /// kicked ball's window ties the fix to where the ball lay for up to a second.
    pub kicks: bool,
    /// A mode whose fix was used (or found by the search) is reported down to this
    /// weight (of the whole belief): 0.01 is, where the fixed modes hold all of it,
    /// a minimum 9.2 in χ² above the best, the margin within which the data leave
    /// two balls.
    pub min_mode_weight: f64,
}

impl Default for BatchFixParams {
    fn default() -> Self {
        Self {
            enabled: true,
            window_s: 1.0,
            max_images_per_robot: 30,
            interval_s: 0.1,
            max_interval_s: 0.2,
            distance_common_sigma: 0.10,
            max_chi2_per_dof: 4.0,
            max_shift_m: 0.3,
            max_speed_mps: 1.0,
            max_robots: 8,
            search_interval_s: 1.0,
            min_mode_weight: 0.01,
            kicks: true,
        }
    }
}

impl BatchFixParams {
    /// `window_s` in µs of capture time.
    pub(crate) fn window_us(&self) -> u64 {
        (self.window_s * 1e6) as u64
    }

    /// The interval between attempts after `calm` agreeing fixes in a row, µs:
    /// `interval_s` doubled `calm` times, at most `max_interval_s`.
    pub(crate) fn interval_us(&self, calm: u32) -> u64 {
        let grown = self.interval_s * f64::from(1u32 << calm.min(16));
        (grown.min(self.max_interval_s.max(self.interval_s)) * 1e6) as u64
    }

    pub fn validate(&self) -> Result<(), String> {
        check_non_negative(
            "ball_fix",
            &[
                ("window_s", self.window_s),
                ("interval_s", self.interval_s),
                ("max_interval_s", self.max_interval_s),
                ("distance_common_sigma", self.distance_common_sigma),
                ("max_chi2_per_dof", self.max_chi2_per_dof),
                ("max_shift_m", self.max_shift_m),
                ("max_speed_mps", self.max_speed_mps),
                ("search_interval_s", self.search_interval_s),
                ("min_mode_weight", self.min_mode_weight),
            ],
        )?;
        if self.max_interval_s > self.window_s.max(self.interval_s) {
            return Err("ball_fix.max_interval_s must be at most window_s (or interval_s)".into());
        }
        if self.max_robots == 0 || self.max_robots > 64 {
            return Err("ball_fix.max_robots must be in 1..=64".into());
        }
        if self.max_images_per_robot == 0 || self.max_images_per_robot > 1000 {
            return Err("ball_fix.max_images_per_robot must be in 1..=1000".into());
        }
        if self.min_mode_weight > 1.0 {
            return Err("ball_fix.min_mode_weight must be in 0..=1".into());
        }
        Ok(())
    }
}

/// One image of one robot, with where the robot stood then relative to its newest
/// image (composed from the odometry in between).
#[derive(Debug, Clone, PartialEq)]
pub struct FixImage {
    pub capture_us: u64,
    pub offset: Pose2,
    pub ball: Option<BallPercept>,
    pub flags: Vec<FlagPercept>,
    pub goals: Vec<GoalPercept>,
}

/// One robot's images (newest last), a prior on its newest pose when its localizer
/// may be trusted independently of the ball, and a pose to start from.
#[derive(Debug, Clone, PartialEq)]
pub struct FixRobot {
    pub images: Vec<FixImage>,
    pub prior: Option<(Pose2, Matrix3<f64>)>,
    pub start: Option<Pose2>,
}

/// The solved ball: its position, covariance, χ² and degrees of freedom, and the
/// robots' newest poses (warm starts for the next fix).
#[derive(Debug, Clone, PartialEq)]
pub struct BallFix {
    pub position: Vec2,
    pub covariance: Matrix2<f64>,
    pub chi2: f64,
    pub dof: usize,
    pub poses: Vec<Pose2>,
    /// ln of the fix's Laplace evidence, −χ²/2 − ½ ln det H (H the Gauss–Newton
    /// Hessian of the ball's position and the poses), up to a constant the fixes of
    /// one problem share: the relative weight of two of its minima.
    pub log_evidence: f64,
    path: BallPath,
}

impl BallFix {
    /// The ball's path as solved (its position at any time after the fix).
    pub(crate) fn path(&self) -> BallPath {
        self.path
    }
}

/// Ball starts of `FixProblem::search` along the carpet's length and width (cells
/// about 1 m wide on the 4-legged field: the loci's crossings lie further apart).
const SEARCH_GRID: (usize, usize) = (6, 4);

/// Most images per robot the search solves on: its minima are only where later
/// attempts start, and they solve there on every image.
const SEARCH_IMAGES_PER_ROBOT: usize = 5;

/// How far (plus 15 % of the ball's distance) a start pose may put the ball it saw
/// last from where the solve starts the ball, m.
const START_BALL_TOLERANCE_M: f64 = 0.25;

/// Most Gauss–Newton iterations of one solve (a start 10–30 cm off converges in
/// tens; a cap of 30 left some 0.4 m off on the offline placements).
const MAX_ITERATIONS: usize = 100;

/// Unknowns of the ball: where it stops (or lies), the direction it rolls in, and
/// when it stops (s after the newest image; ≤ 0: it lay still from then on).
const BALL: usize = 4;

/// How the ball moved over the window.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    /// Lying still.
    Still,
    /// Rolling at a constant deceleration to a stop (and lying there after it).
    Rolling,
    /// Lying still until kicked this many seconds before the fix's time (its newest
    /// image's), then rolling like `Rolling`: a window that spans a kick holds both.
    KickedBefore(f64),
}

impl Motion {
    fn rolls(self) -> bool {
        self != Motion::Still
    }

    /// The time the path is evaluated at for an image `dt_s` after the newest one:
    /// a kicked ball lay where the kick found it before the kick.
    fn moving_time(self, dt_s: f64) -> f64 {
        match self {
            Motion::KickedBefore(s) => dt_s.max(-s),
            _ => dt_s,
        }
    }
}

/// The ball over the window: lying still, or rolling at a constant deceleration to
/// a stop (and lying there after it), from the start of the window or from a kick.
/// C¹ in its unknowns, so the solver can move a rolling ball to a stopped one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BallPath {
    stop: Vec2,
    heading: f64,
    stop_in_s: f64,
    deceleration: f64,
    motion: Motion,
}

impl BallPath {
    fn from_unknowns(x: &DVector<f64>, deceleration: f64, motion: Motion) -> Self {
        Self {
            stop: Vec2::new(x[0], x[1]),
            heading: x[2],
            stop_in_s: x[3],
            deceleration,
            motion,
        }
    }

    /// Where the ball was (is) `dt_s` after the time the fix was solved for.
    pub(crate) fn at(&self, dt_s: f64) -> Vec2 {
        if !self.motion.rolls() {
            return self.stop;
        }
        let r = (self.stop_in_s - self.motion.moving_time(dt_s)).max(0.0);
        let (s, c) = self.heading.sin_cos();
        self.stop - Vec2::new(c, s) * (0.5 * self.deceleration * r * r)
    }

    /// Where a kicked ball lay before its kick.
    pub(crate) fn kicked_from(&self) -> Option<Vec2> {
        match self.motion {
            Motion::KickedBefore(s) => Some(self.at(-s)),
            _ => None,
        }
    }

    /// ∂ of `at(dt_s)` by the stop point's x and y, the heading and the stop time.
    fn at_by_unknowns(&self, dt_s: f64) -> [Vec2; BALL] {
        let r = (self.stop_in_s - self.motion.moving_time(dt_s)).max(0.0);
        if !self.motion.rolls() || r == 0.0 {
            return [Vec2::x(), Vec2::y(), Vec2::zeros(), Vec2::zeros()];
        }
        let (s, c) = self.heading.sin_cos();
        let k = 0.5 * self.deceleration;
        [
            Vec2::x(),
            Vec2::y(),
            Vec2::new(s, -c) * (k * r * r),
            -Vec2::new(c, s) * (2.0 * k * r),
        ]
    }
}

/// The times before the fix's time (its newest image's) a kick is tried at, s. None sooner: the few
/// images after a kick 0.15 s back let its unknowns fit a per-image noise offset
/// (Table-1 placements, seed 1: 12 trials changed, one 0.03 → 0.23 m), and a ball
/// rolled for 0.15 s is rarely yet beyond its percepts' noise.
const KICK_BEFORE_S: [f64; 4] = [0.25, 0.4, 0.55, 0.75];

/// A kick is tried when the newest percepts put the ball this far from the still
/// fix, and taken only when the kicked ball rolled this far since, m.
const KICK_MIN_MOVE_M: f64 = 0.1;

/// Parabola steps that refine the kick time between the times tried.
const KICK_REFINEMENTS: usize = 2;

/// Images a kick needs before it: the window's oldest reaches at least this much
/// further back than the kick, s.
const KICK_MIN_BEFORE_S: f64 = 0.05;

/// Degrees of freedom a still fit needs before a kick is tried: a few images
/// leave a kick's four unknowns free to fit their noise.
const KICK_MIN_DOF: usize = 10;

/// A kicked fix is kept when its χ², in units of its χ² per degree of freedom where
/// that exceeds 1, is this much below the still or rolling one's: χ²₃'s 99.3 %
/// quantile (a heading and a stop time more than the still ball's, and the kick
/// time searched).
const KICK_CHI2: f64 = 12.0;

/// What a measurement predicts.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    Ball,
    FlagCentre(usize),
    FlagEdge(usize, bool),
    Post(usize, bool),
}

#[derive(Debug, Clone, Copy)]
struct Bearing {
    target: Target,
    z: f64,
    /// Own σ and gain on the image's common offset, rad.
    sigma: f64,
    gain: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum DistanceKind {
    /// The ball's (`width_derived`: read from its width, so its σ grows with d²).
    Ball { width_derived: bool },
    /// A client-measured beacon distance.
    Flag(usize),
}

#[derive(Debug, Clone, Copy)]
struct Distance {
    kind: DistanceKind,
    z: f64,
    /// Own σ of the relative residual, at the measured distance.
    sigma: f64,
}

/// One image's measurements, or the mean of `count` images taken from one place
/// within `POOL_SPAN_S` that saw the same things (a standing robot), with the σ of
/// such a mean.
#[derive(Clone)]
struct ImageMeas {
    offset: Pose2,
    dt_s: f64,
    bearings: Vec<Bearing>,
    distances: Vec<Distance>,
    count: f64,
    /// When the first image of the pool was taken.
    first_dt_s: f64,
    /// When each image of a pool was taken (empty for a single image): a rolling
    /// ball's prediction for the pool is the mean of its predictions at these times,
    /// not the one at their mean time (a pool that spans a kick holds the ball both
    /// lying and rolling).
    times: Vec<f64>,
}

impl ImageMeas {
    /// Whether `other` was taken from the same place and saw the same things.
    fn poolable(&self, other: &ImageMeas) -> bool {
        let (a, b) = (&self.offset, &other.offset);
        (other.dt_s - self.first_dt_s).abs() < POOL_SPAN_S
            && (a.x - b.x).abs() < 1e-4
            && (a.y - b.y).abs() < 1e-4
            && normalize_angle(a.theta - b.theta).abs() < 1e-4
            && self.bearings.len() == other.bearings.len()
            && self.distances.len() == other.distances.len()
            && self
                .bearings
                .iter()
                .zip(&other.bearings)
                .all(|(p, q)| p.target == q.target)
            && self
                .distances
                .iter()
                .zip(&other.distances)
                .all(|(p, q)| p.kind == q.kind)
    }

    /// Takes `other` into the mean.
    fn pool(&mut self, other: &ImageMeas) {
        if self.times.is_empty() {
            self.times.push(self.dt_s);
        }
        match other.times.as_slice() {
            [] => self.times.push(other.dt_s),
            times => self.times.extend_from_slice(times),
        }
        let n = self.count + other.count;
        let w = other.count / n;
        for (p, q) in self.bearings.iter_mut().zip(&other.bearings) {
            p.z = normalize_angle(p.z + w * normalize_angle(q.z - p.z));
        }
        for (p, q) in self.distances.iter_mut().zip(&other.distances) {
            p.z += w * (q.z - p.z);
        }
        self.dt_s += w * (other.dt_s - self.dt_s);
        self.count = n;
    }
}

/// The mean of `row` over a pool's images taken at `times`, each with the ball where
/// `path` has it then: the pool's measurements are their images' means, so its
/// prediction is theirs (exact for a bearing, to first order in the ball's motion
/// within the pool for a relative distance).
fn mean_over_times(
    g: &ImageGeometry,
    path: &BallPath,
    times: &[f64],
    row: impl Fn(&ImageGeometry) -> Row,
) -> Row {
    let mut sum = [0.0; ROW];
    let mut at = *g;
    for &t in times {
        at.ball = path.at(t);
        at.ball_by = path.at_by_unknowns(t);
        for (s, v) in sum.iter_mut().zip(row(&at)) {
            *s += v;
        }
    }
    sum.map(|s| s / times.len() as f64)
}

/// Images pooled together span at most this, s: a rolling ball's velocity is in
/// how its images differ over the window, which one mean would lose.
const POOL_SPAN_S: f64 = 0.2;

/// Consecutive images from one place pooled into their means.
fn pooled(images: Vec<ImageMeas>) -> Vec<ImageMeas> {
    let mut out: Vec<ImageMeas> = Vec::with_capacity(images.len());
    for im in images {
        match out.last_mut() {
            Some(last) if last.poolable(&im) => last.pool(&im),
            _ => out.push(im),
        }
    }
    out
}

struct RobotMeas {
    images: Vec<ImageMeas>,
    /// The prior's mean and the Cholesky factor of its inverse covariance (upper).
    prior: Option<(Pose2, Matrix3<f64>)>,
    start: Option<Pose2>,
    /// The newest ball percept, with its image's offset and time (the start poses
    /// put the ball where it was seen).
    newest_ball: Option<(BallPercept, Pose2, f64)>,
    /// It has a prior or an image with two landmarks: it knows where it stands.
    pinned: bool,
}

impl RobotMeas {
    /// Where the newest ball percept puts the ball with the robot's newest pose at
    /// `pose`, its percept, and when it was taken (s after the fix's time).
    fn newest_ball_from(&self, pose: &Pose2) -> Option<(Vec2, BallPercept, f64)> {
        self.newest_ball.map(|(b, offset, dt_s)| {
            let image = pose.moved(&locus_field::geometry::Odometry {
                dx: offset.x,
                dy: offset.y,
                dtheta: offset.theta,
            });
            let seen = image.to_field(Vec2::new(b.bearing.cos(), b.bearing.sin()) * b.distance);
            (seen, b, dt_s)
        })
    }
}

/// The problem: the robots' measurements and what the map and sensor model give them.
pub struct FixProblem {
    /// Beacons (centre, radius) and goals (left post, right post), in map order.
    flags: Vec<(Vec2, f64)>,
    posts: Vec<(Vec2, Vec2)>,
    params: BatchFixParams,
    robots: Vec<RobotMeas>,
    /// The rolling ball's deceleration (`[ball_model]`), m/s².
    deceleration: f64,
}

/// One residual row: its derivatives by the unknowns it depends on (the ball's
/// `BALL`, then its robot's x, y, θ) and, last, the residual itself.
type Row = [f64; ROW];
const ROW: usize = BALL + 4;
const RESIDUAL: usize = ROW - 1;

/// Appends `raw` whitened by the covariance diag(σ²) + g·gᵀ: D^{-1/2}r − β(uᵀD^{-1/2}r)u
/// with u = D^{-1/2}g and β = (1 − 1/√(1+|u|²))/|u|², whose square is its inverse.
/// Linear, so each derivative column is whitened like the residual; columns before
/// `first` are left zero (a cost needs only the residual's).
fn whiten_rows(raw: &[Row], sigma: &[f64], gain: &[f64], first: usize, out: &mut Vec<Row>) {
    let a: f64 = gain.iter().zip(sigma).map(|(g, s)| (g / s).powi(2)).sum();
    let beta = if a > 1e-12 {
        (1.0 - 1.0 / (1.0 + a).sqrt()) / a
    } else {
        0.0
    };
    let mut dot = [0.0; ROW];
    for ((row, g), s) in raw.iter().zip(gain).zip(sigma) {
        let w = g / (s * s);
        for (d, v) in dot.iter_mut().zip(row).skip(first) {
            *d += v * w;
        }
    }
    for ((row, g), s) in raw.iter().zip(gain).zip(sigma) {
        let mut w = [0.0; ROW];
        for ((o, v), d) in w.iter_mut().zip(row).zip(&dot).skip(first) {
            *o = v / s - beta * d * g / s;
        }
        out.push(w);
    }
}

/// σ of a relative distance residual (z/h − 1) measured at `z`, without the image's
/// common scale.
fn distance_own_sigma(
    sm: &SensorModel,
    params: &BatchFixParams,
    kind: DistanceKind,
    z: f64,
) -> f64 {
    let s = match kind {
        DistanceKind::Ball { width_derived } => sm.ball_distance_sigma(z, width_derived),
        DistanceKind::Flag(_) => sm.flag.distance_sigma(z),
    } / z.max(1e-3);
    let common = params.distance_common_sigma;
    (s * s - common * common)
        .max((MIN_DISTANCE_SIGMA / z.max(1e-3)).powi(2))
        .sqrt()
}

/// Where one image was taken and where the ball was then, with their derivatives.
#[derive(Clone, Copy)]
struct ImageGeometry {
    at: Vec2,
    theta: f64,
    /// ∂ of the image's position by the robot's heading.
    at_by_theta: Vec2,
    ball: Vec2,
    /// ∂ of the ball's position by the ball's unknowns.
    ball_by: [Vec2; BALL],
}

impl ImageGeometry {
    /// Bearing to `q` from where the image was taken, its ∂ by that position, and
    /// q − a. Bearing atan2(q − a) − θ: ∂ by a is (dy, −dx)/|d|², by q the opposite,
    /// by θ −1 (the residual z − prediction has the opposite signs).
    fn towards(&self, q: Vec2) -> (f64, Vec2, Vec2) {
        let d = q - self.at;
        let d2 = d.norm_squared().max(1e-12);
        let by_a = Vec2::new(d.y, -d.x) / d2;
        (normalize_angle(d.y.atan2(d.x) - self.theta), by_a, d)
    }

    /// A raw row from a residual's gradient by the image's position (`by_at`), by
    /// the ball's position when it depends on it (`by_ball`), and by the image's
    /// heading.
    fn row(&self, residual: f64, by_at: Vec2, by_ball: Vec2, by_theta: f64) -> Row {
        let mut row = [0.0; ROW];
        for (k, d) in self.ball_by.iter().enumerate() {
            row[k] = by_ball.dot(d);
        }
        row[BALL] = by_at.x;
        row[BALL + 1] = by_at.y;
        row[BALL + 2] = by_at.dot(&self.at_by_theta) + by_theta;
        row[RESIDUAL] = residual;
        row
    }
}

/// One beacon's centre bearing and half width in one image (`bearing_row`).
#[derive(Debug, Clone, Copy)]
struct BeaconEdges {
    flag: usize,
    centre: f64,
    by_a: Vec2,
    half: f64,
    half_by_a: Vec2,
}

/// Which of a robot's rows to take: every `stride`-th image from the newest, with
/// or without the ball's, with or without their derivatives.
#[derive(Debug, Clone, Copy)]
struct Selection {
    stride: usize,
    ball: bool,
    derivatives: bool,
}

impl Selection {
    /// Every row with its derivatives, for a Gauss–Newton step.
    const STEP: Self = Self {
        stride: 1,
        ball: true,
        derivatives: true,
    };
    /// Every row's residual, for a cost.
    const COST: Self = Self {
        stride: 1,
        ball: true,
        derivatives: false,
    };
}

/// Scratch space of one image's raw rows and their σ.
#[derive(Default)]
struct Scratch {
    raw: Vec<Row>,
    sigma: Vec<f64>,
    gain: Vec<f64>,
}

impl Scratch {
    fn clear(&mut self) {
        self.raw.clear();
        self.sigma.clear();
        self.gain.clear();
    }

    fn push(&mut self, row: Row, sigma: f64, gain: f64) {
        self.raw.push(row);
        self.sigma.push(sigma);
        self.gain.push(gain);
    }
}

impl FixProblem {
    /// The measurements of `robots`' images; `time_us` is the time the ball is solved
    /// for (the ball clock; images within `POOL_SPAN_S` of each other may be pooled),
    /// `deceleration` the rolling ball's.
    pub fn new(
        map: &FieldMap,
        sm: &SensorModel,
        params: BatchFixParams,
        robots: &[FixRobot],
        time_us: u64,
        deceleration: f64,
    ) -> Self {
        // An edge's own σ is the camera's (`[sensor_model.camera] edge_sigma_rad`, about
        // a pixel); a centre of two edges has 1/√2 of it. The rest of a kind's bearing
        // σ (Table 1's) is the image's common offset.
        let edge = sm.edge_sigma().max(1e-5);
        let centre = edge / std::f64::consts::SQRT_2;
        let gain = |total: f64, own: f64| (total * total - own * own).max(0.0).sqrt();
        let robots = robots
            .iter()
            .map(|r| {
                let images = r
                    .images
                    .iter()
                    .map(|im| {
                        let mut bearings = Vec::new();
                        let mut distances = Vec::new();
                        if let Some(b) = &im.ball {
                            bearings.push(Bearing {
                                target: Target::Ball,
                                z: b.bearing,
                                sigma: centre,
                                gain: gain(sm.ball.angle_sigma_rad, centre),
                            });
                            let kind = DistanceKind::Ball {
                                width_derived: b.width_derived,
                            };
                            distances.push(Distance {
                                kind,
                                z: b.distance,
                                sigma: distance_own_sigma(sm, &params, kind, b.distance),
                            });
                        }
                        for f in &im.flags {
                            let s = sm.flag.angle_sigma_rad;
                            if f.width_derived {
                                for left in [true, false] {
                                    bearings.push(Bearing {
                                        target: Target::FlagEdge(f.landmark, left),
                                        z: if left {
                                            f.left_bearing
                                        } else {
                                            f.right_bearing
                                        },
                                        sigma: edge,
                                        gain: gain(s, edge),
                                    });
                                }
                            } else {
                                bearings.push(Bearing {
                                    target: Target::FlagCentre(f.landmark),
                                    z: f.bearing(),
                                    sigma: centre,
                                    gain: gain(s, centre),
                                });
                                let kind = DistanceKind::Flag(f.landmark);
                                distances.push(Distance {
                                    kind,
                                    z: f.distance,
                                    sigma: distance_own_sigma(sm, &params, kind, f.distance),
                                });
                            }
                        }
                        for g in &im.goals {
                            let s = sm.goal.angle_sigma_rad;
                            for (left, z) in
                                [(true, g.left_post_bearing), (false, g.right_post_bearing)]
                            {
                                if let Some(z) = z {
                                    bearings.push(Bearing {
                                        target: Target::Post(g.goal, left),
                                        z,
                                        sigma: edge,
                                        gain: gain(s, edge),
                                    });
                                }
                            }
                        }
                        let dt_s = (im.capture_us as f64 - time_us as f64) * 1e-6;
                        ImageMeas {
                            offset: im.offset,
                            dt_s,
                            bearings,
                            distances,
                            count: 1.0,
                            first_dt_s: dt_s,
                            times: Vec::new(),
                        }
                    })
                    .collect();
                let images = pooled(images);
                let prior = r.prior.and_then(|(p, cov)| {
                    let info = cov.try_inverse()?;
                    let chol = info.cholesky()?;
                    Some((p, chol.l().transpose()))
                });
                let pinned = prior.is_some()
                    || r.images
                        .iter()
                        .any(|im| crate::frame::pose_landmarks(&im.flags, &im.goals) >= 2);
                RobotMeas {
                    images,
                    prior,
                    pinned,
                    start: r.start,
                    newest_ball: r.images.iter().rev().find_map(|im| {
                        im.ball
                            .map(|b| (b, im.offset, (im.capture_us as f64 - time_us as f64) * 1e-6))
                    }),
                }
            })
            .collect();
        Self {
            flags: map
                .landmarks
                .iter()
                .map(|l| (Vec2::from(l.position), l.radius))
                .collect(),
            posts: map
                .goals
                .iter()
                .map(|g| (Vec2::from(g.left_post), Vec2::from(g.right_post)))
                .collect(),
            params,
            robots,
            deceleration,
        }
    }

    fn unknowns(&self) -> usize {
        BALL + 3 * self.robots.len()
    }

    /// Whether no robot knows where it stands by itself (a pose prior, or an image
    /// with two landmarks): every pose then comes from one landmark's locus, and two
    /// robots' loci may cross twice (one robot that knows where it stands and sees
    /// the ball pins it).
    pub fn none_pinned(&self) -> bool {
        self.robots.iter().all(|r| !r.pinned)
    }

    /// The still ball solved from the centres of a `SEARCH_GRID` over `carpet` (on
    /// every k-th image, `SEARCH_IMAGES_PER_ROBOT`): the distinct minima (further
    /// apart than `separation_m`, the better kept), best first. All are kept: a
    /// minimum that fits badly on the thinned images may still start a solve on all
    /// of them that runs into a good one (dropping those beyond twice
    /// `max_chi2_per_dof` changed held-out placements, mostly for the worse).
    pub fn search(&self, carpet: &Rect, separation_m: f64) -> Vec<BallFix> {
        let thin = self.thinned(SEARCH_IMAGES_PER_ROBOT);
        let (nx, ny) = SEARCH_GRID;
        let mut found: Vec<BallFix> = Vec::new();
        for i in 0..nx {
            for j in 0..ny {
                let start = Vec2::new(
                    carpet.x_min + (i as f64 + 0.5) / nx as f64 * carpet.width(),
                    carpet.y_min + (j as f64 + 0.5) / ny as f64 * carpet.height(),
                );
                let Some(f) = thin.solve_with(start, Vec2::zeros(), Motion::Still, None) else {
                    continue;
                };
                match found
                    .iter_mut()
                    .find(|g| (g.position - f.position).norm() < separation_m)
                {
                    Some(g) if g.chi2 > f.chi2 => *g = f,
                    Some(_) => {}
                    None => found.push(f),
                }
            }
        }
        found.sort_by(|a, b| a.chi2.total_cmp(&b.chi2));
        found
    }

    /// The problem on every k-th of each robot's images (the newest kept), at most
    /// `most` of them: the same loci and minima, from fewer rows.
    fn thinned(&self, most: usize) -> Self {
        let robots = self
            .robots
            .iter()
            .map(|r| {
                let stride = r.images.len().div_ceil(most.max(1)).max(1);
                let mut images: Vec<ImageMeas> =
                    r.images.iter().rev().step_by(stride).cloned().collect();
                images.reverse();
                RobotMeas {
                    images,
                    prior: r.prior,
                    pinned: r.pinned,
                    start: r.start,
                    newest_ball: r.newest_ball,
                }
            })
            .collect();
        Self {
            flags: self.flags.clone(),
            posts: self.posts.clone(),
            params: self.params,
            robots,
            deceleration: self.deceleration,
        }
    }

    /// The raw row of bearing `m`'s residual in an image taken at `g`.
    fn bearing_row(&self, m: &Bearing, g: &ImageGeometry, edges: &mut Option<BeaconEdges>) -> Row {
        let (prediction, by_at, by_ball) = match m.target {
            Target::Ball => {
                let (b, by_a, _) = g.towards(g.ball);
                (b, by_a, -by_a)
            }
            Target::FlagCentre(i) => {
                let (b, by_a, _) = g.towards(self.flags[i].0);
                (b, by_a, Vec2::zeros())
            }
            Target::FlagEdge(i, left) => {
                // A beacon's two edges come one after the other: its centre's
                // bearing and half width once for both.
                let e = match edges {
                    Some(e) if e.flag == i => *e,
                    _ => *edges.insert(self.beacon_edges(i, g)),
                };
                if left {
                    (e.centre + e.half, e.by_a + e.half_by_a, Vec2::zeros())
                } else {
                    (e.centre - e.half, e.by_a - e.half_by_a, Vec2::zeros())
                }
            }
            Target::Post(goal, left) => {
                let (l, r) = self.posts[goal];
                let (b, by_a, _) = g.towards(if left { l } else { r });
                (b, by_a, Vec2::zeros())
            }
        };
        g.row(normalize_angle(m.z - prediction), -by_at, -by_ball, 1.0)
    }

    /// Beacon `i`'s centre bearing and half angular width seen from `g`, with their
    /// derivatives by the image's position.
    fn beacon_edges(&self, i: usize, g: &ImageGeometry) -> BeaconEdges {
        let (centre, radius) = self.flags[i];
        let (b, by_a, d) = g.towards(centre);
        let dist = d.norm().max(1e-6);
        let rho = radius / dist;
        // Half the beacon's angular width, asin(r/D): ∂ by a is
        // r·d / (D³·√(1 − ρ²)) (none where it is clamped).
        let (half, half_by_a) = if rho < 0.999 {
            (
                rho.asin(),
                d * (radius / (dist.powi(3) * (1.0 - rho * rho).sqrt())),
            )
        } else {
            (0.999f64.asin(), Vec2::zeros())
        };
        BeaconEdges {
            flag: i,
            centre: b,
            by_a,
            half,
            half_by_a,
        }
    }

    /// The raw row of distance `m`'s relative residual z/h − 1 in an image taken at
    /// `g`: ∂ by a is z·d/h³, by the ball's position the opposite.
    fn distance_row(&self, m: &Distance, g: &ImageGeometry) -> Row {
        let (q, ball) = match m.kind {
            DistanceKind::Ball { .. } => (g.ball, true),
            DistanceKind::Flag(i) => (self.flags[i].0, false),
        };
        let d = q - g.at;
        let n = d.norm();
        let h = n.max(1e-3);
        let by_at = if n > 1e-3 {
            d * (m.z / h.powi(3))
        } else {
            Vec2::zeros()
        };
        let by_ball = if ball { -by_at } else { Vec2::zeros() };
        g.row(m.z / h - 1.0, by_at, by_ball, 0.0)
    }

    /// Appends robot `r`'s whitened rows at its newest pose `pose` and the ball on
    /// `path`, of the images and measurements `select` takes.
    fn robot_rows(
        &self,
        r: usize,
        pose: &Pose2,
        path: &BallPath,
        select: Selection,
        scratch: &mut Scratch,
        out: &mut Vec<Row>,
    ) {
        let robot = &self.robots[r];
        let first = if select.derivatives { 0 } else { RESIDUAL };
        let (s, c) = pose.theta.sin_cos();
        for im in robot.images.iter().rev().step_by(select.stride.max(1)) {
            let o = im.offset.position();
            let g = ImageGeometry {
                at: pose.to_field(o),
                theta: pose.theta + im.offset.theta,
                at_by_theta: Vec2::new(-s * o.x - c * o.y, c * o.x - s * o.y),
                ball: path.at(im.dt_s),
                ball_by: path.at_by_unknowns(im.dt_s),
            };
            // A pool of n images: its mean's σ are 1/√n of one image's.
            let own = 1.0 / im.count.sqrt();
            let pooled_roll = path.motion.rolls() && !im.times.is_empty();
            scratch.clear();
            let mut edges = None;
            for m in im
                .bearings
                .iter()
                .filter(|m| select.ball || m.target != Target::Ball)
            {
                let row = if pooled_roll && m.target == Target::Ball {
                    mean_over_times(&g, path, &im.times, |g| self.bearing_row(m, g, &mut None))
                } else {
                    self.bearing_row(m, &g, &mut edges)
                };
                scratch.push(row, m.sigma * own, m.gain * own);
            }
            whiten_rows(&scratch.raw, &scratch.sigma, &scratch.gain, first, out);
            scratch.clear();
            for m in im
                .distances
                .iter()
                .filter(|m| select.ball || !matches!(m.kind, DistanceKind::Ball { .. }))
            {
                let row = if pooled_roll && matches!(m.kind, DistanceKind::Ball { .. }) {
                    mean_over_times(&g, path, &im.times, |g| self.distance_row(m, g))
                } else {
                    self.distance_row(m, &g)
                };
                scratch.push(row, m.sigma * own, self.params.distance_common_sigma * own);
            }
            whiten_rows(&scratch.raw, &scratch.sigma, &scratch.gain, first, out);
        }
        if let Some((p0, u)) = &robot.prior {
            let d = nalgebra::Vector3::new(
                pose.x - p0.x,
                pose.y - p0.y,
                normalize_angle(pose.theta - p0.theta),
            );
            let w = u * d;
            for i in 0..3 {
                let mut row = [0.0; ROW];
                for j in 0..3 {
                    row[BALL + j] = u[(i, j)];
                }
                row[RESIDUAL] = w[i];
                out.push(row);
            }
        }
    }

    /// Robot `r`'s χ² over the rows `select` takes, and their number.
    fn robot_cost(
        &self,
        r: usize,
        pose: &Pose2,
        path: &BallPath,
        select: Selection,
        scratch: &mut Scratch,
        buf: &mut Vec<Row>,
    ) -> (f64, usize) {
        buf.clear();
        self.robot_rows(r, pose, path, select, scratch, buf);
        (buf.iter().map(|row| row[RESIDUAL].powi(2)).sum(), buf.len())
    }

    fn pose_of(x: &DVector<f64>, r: usize) -> Pose2 {
        Pose2::new(x[BALL + 3 * r], x[BALL + 1 + 3 * r], x[BALL + 2 + 3 * r])
    }

    fn cost(
        &self,
        x: &DVector<f64>,
        motion: Motion,
        scratch: &mut Scratch,
        buf: &mut Vec<Row>,
    ) -> f64 {
        let path = BallPath::from_unknowns(x, self.deceleration, motion);
        (0..self.robots.len())
            .map(|r| {
                self.robot_cost(
                    r,
                    &Self::pose_of(x, r),
                    &path,
                    Selection::COST,
                    scratch,
                    buf,
                )
                .0
            })
            .sum()
    }

    /// A start pose for robot `r` with the ball on `path`: the first of `warm` (the
    /// still fix's, for the rolling one), the last fix's pose moved by odometry and
    /// the localizer's whose landmarks (and prior) fit within `max_chi2_per_dof` —
    /// the ball's rows are left out of that test, as the ball may start cm off.
    /// When none fits, the least costly over the robot's images of those and of the
    /// turns about the ball that put it where the newest image saw it (scored on
    /// three of the images).
    fn start_pose(
        &self,
        r: usize,
        path: &BallPath,
        warm: Option<Pose2>,
        scratch: &mut Scratch,
        buf: &mut Vec<Row>,
    ) -> Pose2 {
        let robot = &self.robots[r];
        let landmarks = Selection {
            ball: false,
            ..Selection::COST
        };
        let candidates = [warm, robot.start, robot.prior.map(|(p, _)| p)];
        // A pose from which the newest ball percept lands far from the ball's start
        // belongs to another minimum (two loci crossing twice): the solve would run
        // there from it.
        let sees_the_start = |p: &Pose2| {
            robot.newest_ball_from(p).is_none_or(|(seen, b, dt_s)| {
                (seen - path.at(dt_s)).norm() <= START_BALL_TOLERANCE_M + 0.15 * b.distance
            })
        };
        for p in candidates.iter().flatten() {
            let (landmark_cost, rows) = self.robot_cost(r, p, path, landmarks, scratch, buf);
            if rows > 0
                && landmark_cost <= self.params.max_chi2_per_dof * rows as f64
                && sees_the_start(p)
            {
                return *p;
            }
        }
        let mut best: Option<(f64, Pose2)> = None;
        for p in candidates.iter().flatten() {
            let (cost, _) = self.robot_cost(r, p, path, Selection::COST, scratch, buf);
            if best.is_none_or(|(c0, _)| cost < c0) {
                best = Some((cost, *p));
            }
        }
        if let Some((b, offset, dt_s)) = robot.newest_ball {
            // Turns about where the ball was then that put it at (bearing, distance)
            // of that image; the newest pose is that image's pose less its offset.
            let q = Vec2::new(b.bearing.cos(), b.bearing.sin()) * b.distance;
            let seen = path.at(dt_s);
            let back = offset.to_robot(Vec2::zeros());
            let sampled = Selection {
                stride: robot.images.len().div_ceil(3),
                ..Selection::COST
            };
            let mut turn: Option<(f64, Pose2)> = None;
            for k in 0..72 {
                let theta = normalize_angle(f64::from(k) * std::f64::consts::PI / 36.0);
                let (s, c) = theta.sin_cos();
                let at = seen - Vec2::new(c * q.x - s * q.y, s * q.x + c * q.y);
                let image = Pose2::new(at.x, at.y, theta);
                let newest = image.to_field(back);
                let p = Pose2::new(newest.x, newest.y, normalize_angle(theta - offset.theta));
                let (cost, _) = self.robot_cost(r, &p, path, sampled, scratch, buf);
                if turn.is_none_or(|(c0, _)| cost < c0) {
                    turn = Some((cost, p));
                }
            }
            if let Some((_, p)) = turn {
                let (cost, _) = self.robot_cost(r, &p, path, Selection::COST, scratch, buf);
                if best.is_none_or(|(c0, _)| cost < c0) {
                    best = Some((cost, p));
                }
            }
        }
        best.map_or(Pose2::default(), |(_, p)| p)
    }

    /// Solves from the ball at `start` (moving at `velocity`, the filter's) as lying
    /// still and, when that may not be all, as rolling to a stop (from the still
    /// fix's poses); the rolling one is kept only when it fits better than its two
    /// more unknowns would by chance (Δχ² beyond χ²₂'s 99 % quantile). The rolling
    /// model is tried when the still one failed, when the ball the filter has would
    /// roll further than the still fix's σ before it stops, or when the still fit's
    /// χ² lies beyond 3σ of its χ² distribution; otherwise it could not change the
    /// fix by more than its σ and costs as much again. With `kicks`, a ball kicked
    /// within the window replaces either when its χ², in units of its own χ² per
    /// degree of freedom, is lower by more than `KICK_CHI2` (`solve_kicked`). `None`
    /// when none converges to a finite fix.
    pub fn solve(&self, start: Vec2, velocity: Vec2) -> Option<BallFix> {
        let still = self.solve_with(start, velocity, Motion::Still, None);
        let kicked = still
            .as_ref()
            .filter(|_| self.params.kicks)
            .and_then(|f| self.solve_kicked(f));
        let best = self.still_or_rolling(still, start, velocity);
        match (best, kicked) {
            (Some(a), Some(k)) => {
                // Δχ² in units of the kicked fit's χ² per degree of freedom where
                // that exceeds 1 (the Birge ratio: noise larger than the model's
                // would otherwise make a kick out of it).
                let birge = (k.chi2 / k.dof.max(1) as f64).max(1.0);
                Some(if (a.chi2 - k.chi2) / birge > KICK_CHI2 {
                    k
                } else {
                    a
                })
            }
            (a, k) => a.or(k),
        }
    }

    /// The still fix `still`, or the rolling one where that may fit better (see
    /// `solve`).
    fn still_or_rolling(
        &self,
        still: Option<BallFix>,
        start: Vec2,
        velocity: Vec2,
    ) -> Option<BallFix> {
        if let Some(f) = &still {
            let dof = f.dof as f64;
            let roll = if self.deceleration > 0.0 {
                velocity.norm_squared() / (2.0 * self.deceleration)
            } else {
                f64::INFINITY
            };
            if roll <= f.covariance.trace().sqrt() && f.chi2 <= dof + 3.0 * (2.0 * dof).sqrt() {
                return still;
            }
        }
        let rolling = self.solve_with(
            start,
            velocity,
            Motion::Rolling,
            still.as_ref().map(|f| f.poses.as_slice()),
        );
        match (still, rolling) {
            (Some(a), Some(b)) => Some(if a.chi2 - b.chi2 > 9.21 { b } else { a }),
            (a, b) => a.or(b),
        }
    }

    /// The best fix of a ball kicked within the window (at one of `KICK_BEFORE_S`
    /// with images before it, or refined between the best and its neighbours) that
    /// rolled at least `KICK_MIN_MOVE_M` since. Tried when the still fit has
    /// `KICK_MIN_DOF` and the robots' newest percepts, seen from the still fix's
    /// poses, put the ball (the mean of those within the latest kick time tried)
    /// more than `KICK_MIN_MOVE_M` from where the
    /// still fix has it, or the still fit's χ² lies beyond 2σ of its distribution:
    /// it starts rolling from the still fix's place to where they saw it.
    fn solve_kicked(&self, still: &BallFix) -> Option<BallFix> {
        if still.dof < KICK_MIN_DOF {
            return None;
        }
        let mut seen = Vec2::zeros();
        let mut count = 0.0;
        for (robot, pose) in self.robots.iter().zip(&still.poses) {
            // A sighting from before the latest kick tried would pull the mean back.
            if let Some((at, _, _)) = robot
                .newest_ball_from(pose)
                .filter(|(_, _, dt_s)| *dt_s >= -KICK_BEFORE_S[0])
            {
                seen += at;
                count += 1.0;
            }
        }
        let seen_now = seen / count;
        if count == 0.0 || !seen_now.iter().all(|v| v.is_finite()) {
            return None;
        }
        let moved = seen_now - still.position;
        let dof = still.dof as f64;
        let fits = still.chi2 <= dof + 2.0 * (2.0 * dof).sqrt();
        if moved.norm() < KICK_MIN_MOVE_M && fits {
            return None;
        }
        // A kick needs images from before it (after a fast ball slowed down the
        // window may be short): without, the kicked fit is the rolling one.
        let oldest_dt_s = self
            .robots
            .iter()
            .flat_map(|r| r.images.iter().map(|im| im.first_dt_s))
            .fold(0.0, f64::min);
        let rolled = |f: &BallFix| {
            f.path
                .kicked_from()
                .is_some_and(|from| (f.position - from).norm() >= KICK_MIN_MOVE_M)
        };
        // A fit that lies still after the kick is a still ball's (found from another
        // start), not a kick.
        let solve_at = |before_s: f64| {
            self.solve_with(
                seen_now,
                moved / before_s,
                Motion::KickedBefore(before_s),
                Some(&still.poses),
            )
            .filter(rolled)
        };
        let mut tried: Vec<(f64, Option<BallFix>)> = KICK_BEFORE_S
            .iter()
            .filter(|&&t| -t >= oldest_dt_s + KICK_MIN_BEFORE_S)
            .map(|&t| (t, solve_at(t)))
            .collect();
        // The kick between the times tried: at the vertex of the parabola through the
        // best one and its neighbours, twice (χ² is a parabola in the kick time only
        // near its minimum).
        for _ in 0..KICK_REFINEMENTS {
            let chi2 = |k: usize| tried[k].1.as_ref().map_or(f64::INFINITY, |f| f.chi2);
            let Some(i) = (0..tried.len()).min_by(|&a, &b| chi2(a).total_cmp(&chi2(b))) else {
                break;
            };
            if i == 0
                || i + 1 >= tried.len()
                || !chi2(i - 1).is_finite()
                || !chi2(i + 1).is_finite()
            {
                break;
            }
            let (t0, t1, t2) = (tried[i - 1].0, tried[i].0, tried[i + 1].0);
            let (c0, c1, c2) = (chi2(i - 1), chi2(i), chi2(i + 1));
            let den = (t1 - t0) * (c1 - c2) - (t1 - t2) * (c1 - c0);
            if den.abs() <= 1e-12 {
                break;
            }
            let t =
                t1 - 0.5 * ((t1 - t0).powi(2) * (c1 - c2) - (t1 - t2).powi(2) * (c1 - c0)) / den;
            if !(t > t0 && t < t2) || (t - t1).abs() < 1e-3 {
                break;
            }
            let at = if t < t1 { i } else { i + 1 };
            tried.insert(at, (t, solve_at(t)));
        }
        tried
            .into_iter()
            .filter_map(|(_, f)| f)
            .min_by(|a, b| a.chi2.total_cmp(&b.chi2))
    }

    fn solve_with(
        &self,
        start: Vec2,
        velocity: Vec2,
        motion: Motion,
        warm: Option<&[Pose2]>,
    ) -> Option<BallFix> {
        let rolling = motion.rolls();
        let n = self.unknowns();
        let (mut scratch, mut buf) = (Scratch::default(), Vec::new());
        let mut x = DVector::zeros(n);
        // Rolling: it stops after speed / deceleration, that far on along its way.
        let speed = velocity.norm();
        let stop_in = if rolling && self.deceleration > 0.0 {
            speed / self.deceleration
        } else {
            0.0
        };
        let heading = velocity.y.atan2(velocity.x);
        let ahead =
            Vec2::new(heading.cos(), heading.sin()) * (0.5 * self.deceleration * stop_in * stop_in);
        x[0] = start.x + ahead.x;
        x[1] = start.y + ahead.y;
        x[2] = heading;
        x[3] = stop_in;
        let path = BallPath::from_unknowns(&x, self.deceleration, motion);
        for r in 0..self.robots.len() {
            let warm = warm.and_then(|w| w.get(r).copied());
            let p = self.start_pose(r, &path, warm, &mut scratch, &mut buf);
            x[BALL + 3 * r] = p.x;
            x[BALL + 1 + 3 * r] = p.y;
            x[BALL + 2 + 3 * r] = p.theta;
        }
        let mut cost = self.cost(&x, motion, &mut scratch, &mut buf);
        let mut lambda = 1e-3;
        let mut hessian = DMatrix::zeros(n, n);
        for _ in 0..MAX_ITERATIONS {
            hessian.fill(0.0);
            let mut gradient = DVector::zeros(n);
            let path = BallPath::from_unknowns(&x, self.deceleration, motion);
            for r in 0..self.robots.len() {
                buf.clear();
                self.robot_rows(
                    r,
                    &Self::pose_of(&x, r),
                    &path,
                    Selection::STEP,
                    &mut scratch,
                    &mut buf,
                );
                // This robot's block of JᵀJ and Jᵀe, over the ball's and its unknowns.
                let mut block = [[0.0; RESIDUAL]; RESIDUAL];
                let mut g = [0.0; RESIDUAL];
                for row in &buf {
                    for a in 0..RESIDUAL {
                        g[a] += row[a] * row[RESIDUAL];
                        for b in a..RESIDUAL {
                            block[a][b] += row[a] * row[b];
                        }
                    }
                }
                let idx = [0, 1, 2, 3, BALL + 3 * r, BALL + 1 + 3 * r, BALL + 2 + 3 * r];
                for a in 0..RESIDUAL {
                    gradient[idx[a]] += g[a];
                    for b in a..RESIDUAL {
                        hessian[(idx[a], idx[b])] += block[a][b];
                        if a != b {
                            hessian[(idx[b], idx[a])] += block[a][b];
                        }
                    }
                }
            }
            if !rolling {
                // A still ball has no heading or stop time: hold them.
                hessian[(2, 2)] = 1.0;
                hessian[(3, 3)] = 1.0;
            }
            let mut improved = false;
            let mut decrease = 0.0;
            for _ in 0..10 {
                let mut damped = hessian.clone();
                for i in 0..n {
                    damped[(i, i)] += lambda * (hessian[(i, i)] + 1e-9);
                }
                let Some(step) = damped.cholesky().map(|c| c.solve(&(-&gradient))) else {
                    lambda *= 10.0;
                    continue;
                };
                let candidate = &x + &step;
                let c = self.cost(&candidate, motion, &mut scratch, &mut buf);
                if c.is_finite() && c < cost {
                    decrease = cost - c;
                    x = candidate;
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-7);
                    improved = true;
                    break;
                }
                lambda *= 10.0;
            }
            // Converged when χ² falls by less than 0.001 (or a millionth of it; the
            // fix then moves by a few hundredths of its σ).
            if !improved || decrease < (1e-6 * cost).max(1e-3) {
                break;
            }
        }
        let dof = self
            .robots
            .iter()
            .map(|r| {
                r.images
                    .iter()
                    .map(|im| im.bearings.len() + im.distances.len())
                    .sum::<usize>()
                    + if r.prior.is_some() { 3 } else { 0 }
            })
            .sum::<usize>()
            .saturating_sub(if rolling { n } else { n - 2 });
        // The ball's covariance: the inverse Gauss–Newton Hessian's, carried to where
        // it is now (J Σ Jᵀ, J = ∂ position now / ∂ path unknowns).
        let mut h = hessian;
        for i in 0..n {
            h[(i, i)] += 1e-9;
        }
        // The evidence over the ball's position and the poses (a rolling ball's
        // heading and stop time held): a weakly determined roll would otherwise
        // make a poor fit look likely.
        let mut held = h.clone();
        for k in 2..BALL {
            for i in 0..n {
                held[(k, i)] = 0.0;
                held[(i, k)] = 0.0;
            }
            held[(k, k)] = 1.0;
        }
        let log_det = held.cholesky().map_or(f64::INFINITY, |c| {
            2.0 * c.l().diagonal().iter().map(|d| d.ln()).sum::<f64>()
        });
        let inv = h.try_inverse()?;
        let path = BallPath::from_unknowns(&x, self.deceleration, motion);
        let position = path.at(0.0);
        let mut jac = nalgebra::Matrix2x4::zeros();
        for k in 0..BALL {
            let mut q = path;
            let d = 1e-6;
            match k {
                0 => q.stop.x += d,
                1 => q.stop.y += d,
                2 => q.heading += d,
                _ => q.stop_in_s += d,
            }
            jac.set_column(k, &((q.at(0.0) - position) / d));
        }
        let sigma = inv.fixed_view::<4, 4>(0, 0).into_owned();
        let covariance: Matrix2<f64> = jac * sigma * jac.transpose();
        (position.iter().all(|v| v.is_finite())
            && covariance.iter().all(|v| v.is_finite())
            && covariance[(0, 0)] > 0.0
            && covariance[(1, 1)] > 0.0
            && cost.is_finite())
        .then(|| BallFix {
            position,
            covariance,
            chi2: cost,
            dof,
            log_evidence: -0.5 * cost - 0.5 * log_det,
            poses: (0..self.robots.len())
                .map(|r| Self::pose_of(&x, r))
                .collect(),
            path,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_field::observation::goal_post_bearings;
    use locus_field::presets::four_legged_2005;

    /// A robot at `at` facing `target`.
    fn facing(at: Vec2, target: Vec2) -> Pose2 {
        let d = target - at;
        Pose2::new(at.x, at.y, d.y.atan2(d.x))
    }

    /// The exact image of the ball and of beacon `flag` (or goal `goal`) from `pose`.
    fn image(
        map: &FieldMap,
        pose: &Pose2,
        ball: Vec2,
        flag: Option<usize>,
        goal: Option<usize>,
    ) -> FixImage {
        let (bearing, distance) = pose.observe(ball);
        FixImage {
            capture_us: 0,
            offset: Pose2::default(),
            ball: Some(BallPercept {
                bearing,
                distance,
                width_derived: false,
            }),
            flags: flag
                .and_then(|i| FlagPercept::seen_from(map, pose, i))
                .into_iter()
                .collect(),
            goals: goal
                .map(|g| {
                    let (l, r) = goal_post_bearings(pose, &map.goals[g]);
                    GoalPercept {
                        goal: g,
                        left_post_bearing: Some(l),
                        right_post_bearing: Some(r),
                    }
                })
                .into_iter()
                .collect(),
        }
    }

    #[test]
    fn the_rows_derivatives_are_the_residuals_slopes() {
        // Every kind of row (ball, beacon edges and centre with its distance, goal
        // posts, a prior), images taken from odometry offsets, a rolling ball: each
        // derivative column matches the central difference of the residuals.
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let pose = Pose2::new(-0.4, 0.6, -0.7);
        let ball = Vec2::new(0.5, -0.3);
        let mut images = Vec::new();
        for k in 0..4u32 {
            let offset = Pose2::new(
                -0.05 * f64::from(k),
                0.02 * f64::from(k),
                0.1 * f64::from(k),
            );
            let from = pose.moved(&locus_field::geometry::Odometry {
                dx: offset.x,
                dy: offset.y,
                dtheta: offset.theta,
            });
            let mut im = image(&map, &from, ball, Some(k as usize % 2), Some(1));
            im.capture_us = u64::from(k) * 40_000;
            im.offset = offset;
            if k == 1 {
                im.flags[0].width_derived = false;
            }
            images.push(im);
        }
        let robots = [FixRobot {
            images,
            prior: Some((
                pose,
                Matrix3::from_diagonal(&nalgebra::Vector3::new(0.01, 0.02, 0.03)),
            )),
            start: None,
        }];
        let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, 200_000, 0.4);
        // Rolling over the whole window, and kicked 0.1 s back: the images at −0.2,
        // −0.16 and −0.12 s see where the kick found it, the one at −0.08 s the roll.
        for motion in [Motion::Rolling, Motion::KickedBefore(0.1)] {
            let path = BallPath {
                stop: ball + Vec2::new(0.1, 0.05),
                heading: 0.4,
                stop_in_s: 0.5,
                deceleration: 0.4,
                motion,
            };
            let at = Pose2::new(pose.x + 0.03, pose.y - 0.02, pose.theta + 0.05);
            let mut scratch = Scratch::default();
            let rows = |path: &BallPath, at: &Pose2, scratch: &mut Scratch| {
                let mut out = Vec::new();
                problem.robot_rows(0, at, path, Selection::STEP, scratch, &mut out);
                out
            };
            let base = rows(&path, &at, &mut scratch);
            assert!(base.len() > 20, "{}", base.len());
            let h = 1e-6;
            for k in 0..RESIDUAL {
                let bumped = |sign: f64, scratch: &mut Scratch| {
                    let (mut q, mut p) = (path, at);
                    let d = sign * h;
                    match k {
                        0 => q.stop.x += d,
                        1 => q.stop.y += d,
                        2 => q.heading += d,
                        3 => q.stop_in_s += d,
                        4 => p.x += d,
                        5 => p.y += d,
                        _ => p.theta += d,
                    }
                    rows(&q, &p, scratch)
                };
                let (plus, minus) = (bumped(1.0, &mut scratch), bumped(-1.0, &mut scratch));
                for (i, row) in base.iter().enumerate() {
                    let slope = (plus[i][RESIDUAL] - minus[i][RESIDUAL]) / (2.0 * h);
                    assert!(
                        (row[k] - slope).abs() <= 1e-4 * slope.abs().max(1.0),
                        "row {i} column {k}: {} against {slope}",
                        row[k]
                    );
                }
            }
        }
    }

    #[test]
    fn exact_images_give_the_true_ball_and_poses() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let ball = Vec2::new(0.7, -0.4);
        // Three robots that do not know where they stand, each facing the ball and
        // seeing one landmark: two beacons and a goal.
        let poses = [
            (Pose2::new(-0.8, 0.9, 0.0), Some(0), None),
            (Pose2::new(1.8, 0.8, 0.0), Some(3), None),
            (Pose2::new(-0.5, -1.2, 0.0), None, Some(1)),
        ];
        let robots: Vec<FixRobot> = poses
            .iter()
            .map(|(p, flag, goal)| {
                let p = facing(p.position(), ball);
                FixRobot {
                    images: vec![image(&map, &p, ball, *flag, *goal); 5],
                    prior: None,
                    start: None,
                }
            })
            .collect();
        for (i, r) in robots.iter().enumerate() {
            assert!(
                !r.images[0].flags.is_empty() || !r.images[0].goals.is_empty(),
                "robot {i} sees its landmark"
            );
        }
        let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, 0, 0.4);
        let fix = problem
            .solve(ball + Vec2::new(0.25, 0.2), Vec2::zeros())
            .expect("a fix");
        assert!((fix.position - ball).norm() < 1e-3, "{fix:?}");
        assert!(fix.chi2 < 1e-4, "{fix:?}");
        for (k, (p, _, _)) in poses.iter().enumerate() {
            assert!(
                (fix.poses[k].position() - p.position()).norm() < 5e-3,
                "{k}: {:?}",
                fix.poses[k]
            );
        }
        // The covariance: positive definite, a few cm for these σ.
        let sigma = fix.covariance.trace().sqrt();
        assert!(sigma > 0.005 && sigma < 0.3, "{fix:?}");
    }

    #[test]
    fn a_robot_with_two_landmarks_in_one_image_knows_where_it_stands() {
        // One robot sees the ball and a beacon; the other the ball, a beacon and
        // then also a goal with both posts: only the image with two landmarks pins it.
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let ball = Vec2::new(-0.6, 0.3);
        let pose = |x: f64, y: f64| facing(Vec2::new(x, y), ball);
        let one = image(&map, &pose(-0.2, -0.6), ball, Some(1), None);
        let robot = |images: Vec<FixImage>| FixRobot {
            images,
            prior: None,
            start: None,
        };
        let problem = |second: Vec<FixImage>| {
            FixProblem::new(
                &map,
                &sm,
                BatchFixParams::default(),
                &[robot(vec![one.clone()]), robot(second)],
                0,
                0.4,
            )
        };
        let p = pose(0.5, 0.2);
        let beacon = image(&map, &p, ball, Some(3), None);
        let with_goal = image(&map, &p, ball, Some(3), Some(0));
        assert_eq!((beacon.flags.len(), with_goal.goals.len()), (1, 1));
        assert!(problem(vec![beacon.clone(), beacon.clone()]).none_pinned());
        assert!(!problem(vec![beacon, with_goal.clone()]).none_pinned());
        // One post of the goal is a bearing, not a landmark that pins.
        let mut one_post = with_goal;
        one_post.goals[0].right_post_bearing = None;
        assert!(problem(vec![one_post]).none_pinned());
    }

    #[test]
    fn a_search_on_every_kth_image_of_walking_robots_finds_both_crossings() {
        // The two loci of the test below, from robots that walk towards the ball
        // (30 images each, 2 cm apart, no two alike): the search solves on five of
        // each robot's images and still has a minimum at both crossings — exact
        // images, so exactly there.
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let ball = Vec2::new(-0.6, 0.3);
        let mirror = Vec2::new(-2.1, 0.3);
        let robots: Vec<FixRobot> = [(Vec2::new(-0.2, -0.9), 1), (Vec2::new(-0.3, 1.4), 3)]
            .iter()
            .map(|(at, flag)| {
                let newest = facing(*at, ball);
                let images = (0..30u32)
                    .map(|k| {
                        let back = 0.02 * f64::from(29 - k);
                        let p = newest.moved(&locus_field::geometry::Odometry {
                            dx: -back,
                            dy: 0.0,
                            dtheta: 0.0,
                        });
                        let mut im = image(&map, &p, ball, Some(*flag), None);
                        im.capture_us = u64::from(k) * 33_333;
                        im.offset = Pose2::new(-back, 0.0, 0.0);
                        assert_eq!(im.flags.len(), 1, "the robot at {p:?} sees its beacon");
                        im
                    })
                    .collect();
                FixRobot {
                    images,
                    prior: None,
                    start: None,
                }
            })
            .collect();
        let problem = FixProblem::new(
            &map,
            &sm,
            BatchFixParams::default(),
            &robots,
            29 * 33_333,
            0.4,
        );
        let minima = problem.search(&map.carpet, 0.3);
        for p in [ball, mirror] {
            assert!(
                minima.iter().any(|f| (f.position - p).norm() < 0.01),
                "no minimum at {p:?}: {minima:?}"
            );
        }
    }

    #[test]
    fn the_search_finds_both_crossings_of_two_loci_with_like_evidence() {
        // Two robots that do not know where they stand, each seeing the ball and one
        // beacon: each puts the ball on a circle about its beacon, and the circles
        // about the two beacons on x = −1.35 cross at the ball and at its mirror
        // image across that line.
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let ball = Vec2::new(-0.6, 0.3);
        let mirror = Vec2::new(-2.1, 0.3);
        let robots: Vec<FixRobot> = [
            (Pose2::new(-0.2, -0.6, 0.0), 1),
            (Pose2::new(-0.3, 1.2, 0.0), 3),
        ]
        .iter()
        .map(|(p, flag)| {
            let p = facing(p.position(), ball);
            let im = image(&map, &p, ball, Some(*flag), None);
            assert_eq!(im.flags.len(), 1, "the robot at {p:?} sees its beacon");
            FixRobot {
                images: vec![im; 5],
                prior: None,
                start: None,
            }
        })
        .collect();
        let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, 0, 0.4);
        assert!(problem.none_pinned());
        let minima = problem.search(&map.carpet, 0.3);
        let at = |p: Vec2| {
            minima
                .iter()
                .find(|f| (f.position - p).norm() < 0.01)
                .unwrap_or_else(|| panic!("no minimum at {p:?}: {minima:?}"))
        };
        let (a, b) = (at(ball), at(mirror));
        assert!(a.chi2 < 1e-4 && b.chi2 < 1e-4, "{a:?} {b:?}");
        // The loci cross at the same angle at both: neither is much more likely.
        assert!((a.log_evidence - b.log_evidence).abs() < 1.0, "{a:?} {b:?}");
    }

    #[test]
    fn a_rolling_ball_is_fixed_where_it_is_now_and_a_still_one_where_it_lies() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let decel = 0.4;
        // Two robots that know where they stand see the ball and a beacon every
        // 1/30 s for 0.6 s: once lying at p0, once rolling from it at 0.8 m/s and
        // braking.
        let p0 = Vec2::new(-0.6, 0.2);
        let u = Vec2::new(0.8, 0.3);
        let rolled = |t: f64| p0 + u * t - u / u.norm() * (0.5 * decel * t * t);
        let poses = [
            (Pose2::new(-1.5, 1.2, -0.6), 0),
            (Pose2::new(0.9, -1.1, 2.4), 3),
        ];
        let frames = 18u32;
        let end = f64::from(frames - 1) / 30.0;
        let scene = |rolling: bool| -> Vec<FixRobot> {
            let ball = |t: f64| if rolling { rolled(t) } else { p0 };
            localized_scene(&map, &poses, &ball, frames, None)
        };
        let now = (end * 1e6) as u64;
        let params = BatchFixParams::default();
        // The filter's velocity, a little off.
        let velocity = u - u / u.norm() * (decel * end) + Vec2::new(0.05, -0.05);
        let rolling = scene(true);
        let fix = FixProblem::new(&map, &sm, params, &rolling, now, decel)
            .solve(rolled(end) + Vec2::new(0.1, -0.1), velocity)
            .expect("a fix");
        assert!((fix.position - rolled(end)).norm() < 3e-3, "{fix:?}");
        assert!(fix.chi2 / (fix.dof as f64) < 0.01, "{fix:?}");
        // Held still, the rolling ball's images do not fit.
        let problem = FixProblem::new(&map, &sm, params, &rolling, now, decel);
        let still_fit = problem
            .solve_with(rolled(end), Vec2::zeros(), Motion::Still, None)
            .expect("a fix");
        assert!(
            still_fit.chi2 / (still_fit.dof as f64) > params.max_chi2_per_dof,
            "{still_fit:?}"
        );
        // The ball lying still, the filter's velocity noisy: the fix stays at the ball.
        let still = scene(false);
        let fix = FixProblem::new(&map, &sm, params, &still, now, decel)
            .solve(p0 + Vec2::new(0.1, 0.1), Vec2::new(0.1, -0.05))
            .expect("a fix");
        assert!((fix.position - p0).norm() < 1e-3, "{fix:?}");
    }

    /// The two robots (pose, beacon) of the kick tests.
    const KICK_ROBOTS: [(Pose2, usize); 2] = [
        (
            Pose2 {
                x: -1.6,
                y: -1.0,
                theta: 0.5,
            },
            1,
        ),
        (
            Pose2 {
                x: 1.4,
                y: 1.1,
                theta: -2.6,
            },
            2,
        ),
    ];

    /// Localized robots' images every 1/30 s for `frames` frames of the ball at
    /// `ball(t)` and a beacon each (`robots`: pose and beacon), exact or with the
    /// sensor model's noise on every bearing and distance (`noise`: the model and a
    /// seed): what a fix of one window sees.
    fn localized_scene(
        map: &FieldMap,
        robots: &[(Pose2, usize)],
        ball: &dyn Fn(f64) -> Vec2,
        frames: u32,
        noise: Option<(&SensorModel, u64)>,
    ) -> Vec<FixRobot> {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand::rngs::StdRng::seed_from_u64(noise.map_or(0, |(_, seed)| seed));
        let unit = Normal::new(0.0, 1.0).expect("a unit normal");
        robots
            .iter()
            .map(|(pose, flag)| FixRobot {
                images: (0..frames)
                    .map(|k| {
                        let t = f64::from(k) / 30.0;
                        let mut im = image(map, pose, ball(t), Some(*flag), None);
                        im.capture_us = (t * 1e6) as u64;
                        if let Some((sm, _)) = noise {
                            let mut n = || unit.sample(&mut rng);
                            if let Some(b) = &mut im.ball {
                                b.bearing += sm.ball.angle_sigma_rad * n();
                                b.distance += sm.ball_distance_sigma(b.distance, false) * n();
                            }
                            for f in &mut im.flags {
                                let e = sm.edge_sigma();
                                f.left_bearing += e * n();
                                f.right_bearing += e * n();
                                f.distance += sm.flag.distance_sigma(f.distance) * n();
                            }
                        }
                        im
                    })
                    .collect(),
                prior: Some((*pose, Matrix3::from_diagonal_element(0.05f64.powi(2)))),
                start: None,
            })
            .collect()
    }

    #[test]
    fn kicks_are_told_from_noise_over_twenty_windows() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let decel = 0.4;
        let params = BatchFixParams::default();
        let frames = 30u32;
        let end = f64::from(frames - 1) / 30.0;
        let now = (end * 1e6) as u64;
        let p0 = Vec2::new(0.3, -0.4);
        // A still ball: the fix stays still in (nearly) every window.
        let mut kicked = 0;
        for seed in 0..20 {
            let robots = localized_scene(&map, &KICK_ROBOTS, &|_| p0, frames, Some((&sm, seed)));
            let fix = FixProblem::new(&map, &sm, params, &robots, now, decel)
                .solve(p0, Vec2::zeros())
                .expect("a fix");
            kicked += usize::from(fix.path().kicked_from().is_some());
        }
        assert!(
            kicked <= 1,
            "a still ball taken for kicked in {kicked} of 20 windows"
        );
        // Kicked 0.47 s before the newest image at 0.9 m/s: found, and nearer the
        // ball than the still fix, in (nearly) every window, and by the median much
        // nearer.
        let u = Vec2::new(-0.5, 0.75);
        let kick_s = end - 0.47;
        let at = |t: f64| {
            let r = (t - kick_s).max(0.0);
            p0 + u * r - u / u.norm() * (0.5 * decel * r * r)
        };
        let (mut found, mut errors, mut still_errors) = (0, Vec::new(), Vec::new());
        for seed in 0..20 {
            let robots = localized_scene(&map, &KICK_ROBOTS, &at, frames, Some((&sm, 100 + seed)));
            let problem = FixProblem::new(&map, &sm, params, &robots, now, decel);
            let fix = problem.solve(p0, Vec2::zeros()).expect("a fix");
            let still = problem
                .solve_with(p0, Vec2::zeros(), Motion::Still, None)
                .expect("a still fix");
            let error = (fix.position - at(end)).norm();
            let still_error = (still.position - at(end)).norm();
            still_errors.push(still_error);
            errors.push(error);
            found += usize::from(fix.path().kicked_from().is_some() && error < still_error);
        }
        assert!(found >= 18, "kicks found in {found} of 20");
        // The images after the kick pin its direction only so far (σ of a bearing
        // 2 m away, over half a second): the fix is about half as far as the still
        // one.
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (kicked_median, still_median) = (median(&mut errors), median(&mut still_errors));
        assert!(
            kicked_median <= 0.6 * still_median,
            "median {kicked_median:.3} m against the still fix's {still_median:.3} m"
        );
    }

    #[test]
    fn a_ball_kicked_within_the_window_is_fixed_where_it_rolled_to() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let decel = 0.4;
        // Two localized robots see the ball and a beacon every 1/30 s for 0.9 s: it
        // lies at p0 until 0.43 s (0.47 s before the newest image, between the kick
        // times tried), then rolls off at 0.9 m/s. The filter still has it at p0.
        let p0 = Vec2::new(0.3, -0.4);
        let u = Vec2::new(-0.5, 0.75);
        let kick_s = 0.9 - 0.47;
        let at = |t: f64| {
            let r = (t - kick_s).max(0.0);
            p0 + u * r - u / u.norm() * (0.5 * decel * r * r)
        };
        let frames = 28u32;
        let end = f64::from(frames - 1) / 30.0;
        let robots = localized_scene(&map, &KICK_ROBOTS, &at, frames, None);
        let now = (end * 1e6) as u64;
        let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, now, decel);
        let fix = problem.solve(p0, Vec2::zeros()).expect("a fix");
        let truth = at(end);
        // Exact images, but χ² has a kink at every image, so the parabola steps place
        // the kick only near its time (0.47 s: 0.473 found, 3 mm off at the end).
        // The standing robots' images are pooled, each pool predicted as the mean
        // of its images' balls: one pool spans the kick, and predicted at its mean
        // time the fit was 1.4 cm off with χ² 57 over 36 dof.
        assert!(
            (fix.position - truth).norm() < 0.01,
            "{fix:?} truth {truth:?}"
        );
        assert!(fix.chi2 < 0.5 * fix.dof as f64, "{fix:?}");
        let from = fix.path().kicked_from().expect("a kicked fix");
        assert!(
            (from - p0).norm() < 0.03,
            "kicked from {from:?}, not {p0:?}"
        );
        // Neither a still ball nor one rolling over the whole window fits.
        for motion in [Motion::Still, Motion::Rolling] {
            let f = problem
                .solve_with(p0, Vec2::zeros(), motion, None)
                .expect("a fix");
            assert!(f.chi2 - fix.chi2 > KICK_CHI2, "{motion:?}: {f:?}");
        }
    }
}
