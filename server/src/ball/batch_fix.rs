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
//! The ball lies still over the window or rolls to a stop at the ball model's
//! deceleration, whichever the images support (the session fixes only a ball the
//! filter has slow, and a bad fit shows in the χ², which the session checks). The noise model is the
//! server's `[sensor_model]`: an edge's own σ is the camera's edge σ, the rest of a
//! kind's bearing σ (Table 1's) the image's common offset, and the image's distances
//! share one scale; residuals are whitened per image with D + g·gᵀ. A distance's σ is
//! taken at the measured distance: at the hypothesis' distance, without the
//! normalizer, the fix would drift to where the σ are largest (tried on the offline
//! placements with the calibrated camera model, started at the true ball: median
//! 0.12 against 0.06 m).

use crate::frame::{BallPercept, FlagPercept, GoalPercept};
use locus_field::geometry::{Pose2, Vec2, normalize_angle};
use locus_field::map::FieldMap;
use locus_field::params::check_non_negative;
use locus_field::sensor_model::{MIN_DISTANCE_SIGMA, SensorModel};
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3};
use serde::{Deserialize, Serialize};

/// Batch-fix settings (`[ball_fix]` in the server config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatchFixParams {
    /// On: the filter's modes are refined. Off by default: a fix costs 0.9 ms of
    /// standing and 11 ms of walking robots (criterion, three robots × 30 images), and
    /// 100 fields of five walking robots at 30 Hz then got 2.6k of 15k frames/s
    /// through; on a match's field of a few robots it pays (README, "Placements").
    pub enabled: bool,
    /// Images up to this much older than the newest one take part, s.
    pub window_s: f64,
    /// Most images kept per robot (the newest).
    pub max_images_per_robot: usize,
    /// A new fix at most this often (capture time), s; in between, the last one
    /// stands.
    pub interval_s: f64,
    /// σ of the image's common relative distance scale.
    pub distance_common_sigma: f64,
    /// A fix whose χ² per degree of freedom exceeds this is not used (a kicked ball,
    /// a kidnapped robot: the window no longer holds one ball and fixed poses).
    pub max_chi2_per_dof: f64,
    /// A fix further than this from the mode it started at (beyond the mode's 3σ) is
    /// another mode's, not this one's, m.
    pub max_shift_m: f64,
    /// The fix refines a ball the filter has at most this fast, m/s: a fast ball's
    /// window spans a kick and few images of it in one place, and the filter's Kalman
    /// track did better there (rolling-ball test, 1.1–1.6 m/s: 0.042 m with the fix
    /// against 0.022 m without).
    pub max_speed_mps: f64,
    /// Most robots in one fix (those that saw the ball last): the solve's cost grows
    /// with the cube of the unknowns.
    pub max_robots: usize,
}

impl Default for BatchFixParams {
    fn default() -> Self {
        Self {
            enabled: false,
            window_s: 1.0,
            max_images_per_robot: 30,
            interval_s: 0.1,
            distance_common_sigma: 0.10,
            max_chi2_per_dof: 4.0,
            max_shift_m: 0.3,
            max_speed_mps: 1.0,
            max_robots: 8,
        }
    }
}

impl BatchFixParams {
    pub fn validate(&self) -> Result<(), String> {
        check_non_negative(
            "ball_fix",
            &[
                ("window_s", self.window_s),
                ("interval_s", self.interval_s),
                ("distance_common_sigma", self.distance_common_sigma),
                ("max_chi2_per_dof", self.max_chi2_per_dof),
                ("max_shift_m", self.max_shift_m),
                ("max_speed_mps", self.max_speed_mps),
            ],
        )?;
        if self.max_robots == 0 || self.max_robots > 64 {
            return Err("ball_fix.max_robots must be in 1..=64".into());
        }
        if self.max_images_per_robot == 0 || self.max_images_per_robot > 1000 {
            return Err("ball_fix.max_images_per_robot must be in 1..=1000".into());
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
}

/// Most Gauss–Newton iterations of one solve (a start 10–30 cm off converges in
/// tens; a cap of 30 left some 0.4 m off on the offline placements).
const MAX_ITERATIONS: usize = 100;

/// Unknowns of the ball: where it stops (or lies), the direction it rolls in, and
/// when it stops (s after the newest image; ≤ 0: it lay still from then on).
const BALL: usize = 4;

/// The ball over the window: lying still, or rolling at a constant deceleration to
/// a stop (and lying there after it). C¹ in its unknowns, so the solver can move a
/// rolling ball to a stopped one.
#[derive(Debug, Clone, Copy)]
struct BallPath {
    stop: Vec2,
    heading: f64,
    stop_in_s: f64,
    deceleration: f64,
    rolling: bool,
}

impl BallPath {
    fn from_unknowns(x: &DVector<f64>, deceleration: f64, rolling: bool) -> Self {
        Self {
            stop: Vec2::new(x[0], x[1]),
            heading: x[2],
            stop_in_s: x[3],
            deceleration,
            rolling,
        }
    }

    /// Where the ball was `dt_s` after the newest image.
    fn at(&self, dt_s: f64) -> Vec2 {
        if !self.rolling {
            return self.stop;
        }
        let r = (self.stop_in_s - dt_s).max(0.0);
        let (s, c) = self.heading.sin_cos();
        self.stop - Vec2::new(c, s) * (0.5 * self.deceleration * r * r)
    }
}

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
    Ball,
    /// A client-measured beacon distance.
    Flag(usize),
}

#[derive(Debug, Clone, Copy)]
struct Distance {
    kind: DistanceKind,
    z: f64,
}

/// One image's measurements, or the mean of `count` images taken from one place
/// within `POOL_SPAN_S` that saw the same things (a standing robot), with the σ of
/// such a mean.
struct ImageMeas {
    offset: Pose2,
    dt_s: f64,
    bearings: Vec<Bearing>,
    distances: Vec<Distance>,
    count: f64,
    /// When the first image of the pool was taken.
    first_dt_s: f64,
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
}

/// The problem: the robots' measurements and what the map and sensor model give them.
pub struct FixProblem<'a> {
    /// Beacons (centre, radius) and goals (left post, right post), in map order.
    flags: Vec<(Vec2, f64)>,
    posts: Vec<(Vec2, Vec2)>,
    sm: &'a SensorModel,
    params: BatchFixParams,
    robots: Vec<RobotMeas>,
    /// The rolling ball's deceleration (`[ball_model]`), m/s².
    deceleration: f64,
}

/// Appends `r` whitened by the covariance diag(σ²) + g·gᵀ: D^{-1/2}r − β(uᵀD^{-1/2}r)u
/// with u = D^{-1/2}g and β = (1 − 1/√(1+|u|²))/|u|², whose square is its inverse.
fn whiten(r: &[f64], sigma: &[f64], gain: &[f64], out: &mut Vec<f64>) {
    let a: f64 = gain.iter().zip(sigma).map(|(g, s)| (g / s).powi(2)).sum();
    let dot: f64 = r
        .iter()
        .zip(gain)
        .zip(sigma)
        .map(|((r, g), s)| r * g / (s * s))
        .sum();
    let beta = if a > 1e-12 {
        (1.0 - 1.0 / (1.0 + a).sqrt()) / a
    } else {
        0.0
    };
    for ((r, g), s) in r.iter().zip(gain).zip(sigma) {
        out.push(r / s - beta * dot * g / s);
    }
}

impl<'a> FixProblem<'a> {
    /// The measurements of `robots`' images; `time_us` is the time the ball is solved
    /// for (the ball clock; images within `POOL_SPAN_S` of each other may be pooled),
    /// `deceleration` the rolling ball's.
    pub fn new(
        map: &'a FieldMap,
        sm: &'a SensorModel,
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
                            distances.push(Distance {
                                kind: DistanceKind::Ball,
                                z: b.distance,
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
                                distances.push(Distance {
                                    kind: DistanceKind::Flag(f.landmark),
                                    z: f.distance,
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
                        }
                    })
                    .collect();
                let images = pooled(images);
                let prior = r.prior.and_then(|(p, cov)| {
                    let info = cov.try_inverse()?;
                    let chol = info.cholesky()?;
                    Some((p, chol.l().transpose()))
                });
                RobotMeas {
                    images,
                    prior,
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
            sm,
            params,
            robots,
            deceleration,
        }
    }

    fn unknowns(&self) -> usize {
        BALL + 3 * self.robots.len()
    }

    /// Where a post, a flag or the ball stands, and a beacon's radius.
    fn bearing_prediction(&self, t: Target, pose: &Pose2, ball: Vec2) -> f64 {
        match t {
            Target::Ball => pose.bearing_to(ball),
            Target::FlagCentre(i) => pose.bearing_to(self.flags[i].0),
            Target::FlagEdge(i, left) => {
                let (centre, radius) = self.flags[i];
                let (b, d) = pose.observe(centre);
                let half = (radius / d.max(1e-6)).min(0.999).asin();
                if left { b + half } else { b - half }
            }
            Target::Post(g, left) => {
                let (l, r) = self.posts[g];
                pose.bearing_to(if left { l } else { r })
            }
        }
    }

    /// σ of a relative distance residual (z/h − 1) at the predicted distance `h`,
    /// without the image's common scale.
    fn distance_own_sigma(&self, kind: DistanceKind, h: f64) -> f64 {
        let s = match kind {
            DistanceKind::Ball => self.sm.ball_distance_sigma(h),
            DistanceKind::Flag(_) => self.sm.flag.distance_sigma(h),
        } / h.max(1e-3);
        let common = self.params.distance_common_sigma;
        (s * s - common * common)
            .max((MIN_DISTANCE_SIGMA / h.max(1e-3)).powi(2))
            .sqrt()
    }

    /// Appends robot `r`'s whitened residuals at its newest pose `pose` and the ball
    /// on `path`.
    fn robot_residuals(&self, r: usize, pose: &Pose2, path: &BallPath, out: &mut Vec<f64>) {
        let robot = &self.robots[r];
        let (mut res, mut sig, mut gain) = (Vec::new(), Vec::new(), Vec::new());
        for im in &robot.images {
            let at = pose.to_field(im.offset.position());
            let p = Pose2::new(at.x, at.y, normalize_angle(pose.theta + im.offset.theta));
            let ball = path.at(im.dt_s);
            res.clear();
            sig.clear();
            gain.clear();
            // A pool of n images: its mean's σ are 1/√n of one image's.
            let own = 1.0 / im.count.sqrt();
            let common = own;
            for m in &im.bearings {
                res.push(normalize_angle(
                    m.z - self.bearing_prediction(m.target, &p, ball),
                ));
                sig.push(m.sigma * own);
                gain.push(m.gain * common);
            }
            whiten(&res, &sig, &gain, out);
            res.clear();
            sig.clear();
            gain.clear();
            for m in &im.distances {
                let h = match m.kind {
                    DistanceKind::Ball => (ball - p.position()).norm(),
                    DistanceKind::Flag(i) => (self.flags[i].0 - p.position()).norm(),
                }
                .max(1e-3);
                res.push(m.z / h - 1.0);
                sig.push(self.distance_own_sigma(m.kind, m.z) * own);
                gain.push(self.params.distance_common_sigma * common);
            }
            whiten(&res, &sig, &gain, out);
        }
        if let Some((p0, u)) = &robot.prior {
            let d = nalgebra::Vector3::new(
                pose.x - p0.x,
                pose.y - p0.y,
                normalize_angle(pose.theta - p0.theta),
            );
            let w = u * d;
            out.extend(w.iter());
        }
    }

    fn robot_cost(&self, r: usize, pose: &Pose2, path: &BallPath, buf: &mut Vec<f64>) -> f64 {
        buf.clear();
        self.robot_residuals(r, pose, path, buf);
        buf.iter().map(|v| v * v).sum()
    }

    fn pose_of(x: &DVector<f64>, r: usize) -> Pose2 {
        Pose2::new(x[BALL + 3 * r], x[BALL + 1 + 3 * r], x[BALL + 2 + 3 * r])
    }

    fn cost(&self, x: &DVector<f64>, rolling: bool, buf: &mut Vec<f64>) -> f64 {
        let path = BallPath::from_unknowns(x, self.deceleration, rolling);
        (0..self.robots.len())
            .map(|r| self.robot_cost(r, &Self::pose_of(x, r), &path, buf))
            .sum()
    }

    /// A start pose for robot `r` with the ball on `path`: the warm start or the
    /// localizer's pose, or a turn about the ball that puts it where the newest image
    /// saw it — whichever costs least over the robot's images.
    fn start_pose(&self, r: usize, path: &BallPath, buf: &mut Vec<f64>) -> Pose2 {
        let robot = &self.robots[r];
        let mut best = robot.start.map(|p| (self.robot_cost(r, &p, path, buf), p));
        if let Some((b, offset, dt_s)) = robot.newest_ball {
            // Turns about where the ball was then that put it at (bearing, distance)
            // of that image; the newest pose is that image's pose less its offset.
            let q = Vec2::new(b.bearing.cos(), b.bearing.sin()) * b.distance;
            let seen = path.at(dt_s);
            let back = offset.to_robot(Vec2::zeros());
            for k in 0..72 {
                let theta = normalize_angle(f64::from(k) * std::f64::consts::PI / 36.0);
                let (s, c) = theta.sin_cos();
                let at = seen - Vec2::new(c * q.x - s * q.y, s * q.x + c * q.y);
                let image = Pose2::new(at.x, at.y, theta);
                let newest = image.to_field(back);
                let p = Pose2::new(newest.x, newest.y, normalize_angle(theta - offset.theta));
                let cost = self.robot_cost(r, &p, path, buf);
                if best.is_none_or(|(c0, _)| cost < c0) {
                    best = Some((cost, p));
                }
            }
        }
        best.map_or(Pose2::default(), |(_, p)| p)
    }

    /// Solves from the ball at `start` (moving at `velocity`, the filter's) twice —
    /// the ball lying still, and rolling to a stop — and keeps the rolling one only
    /// when it fits better than its two more unknowns would by chance (Δχ² beyond
    /// χ²₂'s 99 % quantile). `None` when neither converges to a finite fix.
    pub fn solve(&self, start: Vec2, velocity: Vec2) -> Option<BallFix> {
        let still = self.solve_with(start, velocity, false);
        let rolling = self.solve_with(start, velocity, true);
        match (still, rolling) {
            (Some(a), Some(b)) => Some(if a.chi2 - b.chi2 > 9.21 { b } else { a }),
            (a, b) => a.or(b),
        }
    }

    fn solve_with(&self, start: Vec2, velocity: Vec2, rolling: bool) -> Option<BallFix> {
        let n = self.unknowns();
        let mut buf = Vec::new();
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
        let path = BallPath::from_unknowns(&x, self.deceleration, rolling);
        for r in 0..self.robots.len() {
            let p = self.start_pose(r, &path, &mut buf);
            x[BALL + 3 * r] = p.x;
            x[BALL + 1 + 3 * r] = p.y;
            x[BALL + 2 + 3 * r] = p.theta;
        }
        let mut cost = self.cost(&x, rolling, &mut buf);
        let mut lambda = 1e-3;
        let mut hessian = DMatrix::zeros(n, n);
        let (mut base, mut bumped) = (Vec::new(), Vec::new());
        for _ in 0..MAX_ITERATIONS {
            hessian.fill(0.0);
            let mut gradient = DVector::zeros(n);
            let path = BallPath::from_unknowns(&x, self.deceleration, rolling);
            for r in 0..self.robots.len() {
                let pose = Self::pose_of(&x, r);
                base.clear();
                self.robot_residuals(r, &pose, &path, &mut base);
                let m = base.len();
                let idx = [0, 1, 2, 3, BALL + 3 * r, BALL + 1 + 3 * r, BALL + 2 + 3 * r];
                let mut jac = [const { Vec::new() }; 7];
                for (k, col) in jac.iter_mut().enumerate() {
                    if !rolling && (k == 2 || k == 3) {
                        col.resize(m, 0.0);
                        continue;
                    }
                    let h = 1e-6;
                    let (mut q, mut p2) = (path, pose);
                    match k {
                        0 => q.stop.x += h,
                        1 => q.stop.y += h,
                        2 => q.heading += h,
                        3 => q.stop_in_s += h,
                        4 => p2.x += h,
                        5 => p2.y += h,
                        _ => p2.theta += h,
                    }
                    bumped.clear();
                    self.robot_residuals(r, &p2, &q, &mut bumped);
                    if bumped.len() != m {
                        return None;
                    }
                    col.extend(bumped.iter().zip(&base).map(|(a, b)| (a - b) / h));
                }
                for a in 0..7 {
                    gradient[idx[a]] += jac[a].iter().zip(&base).map(|(j, e)| j * e).sum::<f64>();
                    for b in 0..7 {
                        hessian[(idx[a], idx[b])] +=
                            jac[a].iter().zip(&jac[b]).map(|(p, q)| p * q).sum::<f64>();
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
                let c = self.cost(&candidate, rolling, &mut buf);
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
            if !improved || decrease < 1e-6 * cost.max(1.0) {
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
        let inv = h.try_inverse()?;
        let path = BallPath::from_unknowns(&x, self.deceleration, rolling);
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
            poses: (0..self.robots.len())
                .map(|r| Self::pose_of(&x, r))
                .collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_field::observation::goal_post_bearings;
    use locus_field::presets::four_legged_2005;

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
            ball: Some(BallPercept { bearing, distance }),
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
                let mut p = *p;
                p.theta = (ball - p.position()).y.atan2((ball - p.position()).x);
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
            poses
                .iter()
                .map(|(pose, flag)| FixRobot {
                    images: (0..frames)
                        .map(|k| {
                            let t = f64::from(k) / 30.0;
                            let b = if rolling { rolled(t) } else { p0 };
                            let mut im = image(&map, pose, b, Some(*flag), None);
                            im.capture_us = (t * 1e6) as u64;
                            im
                        })
                        .collect(),
                    prior: Some((*pose, Matrix3::from_diagonal_element(0.05f64.powi(2)))),
                    start: None,
                })
                .collect()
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
            .solve_with(rolled(end), Vec2::zeros(), false)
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
}
