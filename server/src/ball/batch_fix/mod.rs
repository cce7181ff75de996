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
//! whichever the images support (the session fixes a ball the filter has at most
//! `max_speed_mps` fast, beyond any kick by default, and a bad fit shows in the χ²,
//! which the session checks). The noise model is the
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

mod kick;
mod measurements;
mod path;
mod rows;
mod search;
#[cfg(test)]
mod tests;

use kick::*;
use measurements::*;
pub(crate) use path::BallPath;
use path::*;
use rows::*;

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
    /// cluster away from where the ball was does not count); a ball rolled faster is
    /// fixed only from the images since it became that slow. 1 m/s until the
    /// kick hypothesis and the pools' mean prediction, when a fast ball's window
    /// spanning a kick had no path that fitted it; since, the fix follows a fast
    /// ball better than the filter alone (rolling-ball test at 1.58 m/s, seeds
    /// 1–20: median 0.008 against 0.026 m with 1 m/s; the match's seen p90 0.23
    /// against 0.26 m), so the default, 10 m/s, is beyond any kick.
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
            max_speed_mps: 10.0,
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

/// How far (plus 15 % of the ball's distance) a start pose may put the ball it saw
/// last from where the solve starts the ball, m.
const START_BALL_TOLERANCE_M: f64 = 0.25;

/// Most Gauss–Newton iterations of one solve (a start 10–30 cm off converges in
/// tens; a cap of 30 left some 0.4 m off on the offline placements).
const MAX_ITERATIONS: usize = 100;

/// Unknowns of the ball: where it stops (or lies), the direction it rolls in, and
/// when it stops (s after the newest image; ≤ 0: it lay still from then on).
const BALL: usize = 4;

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
