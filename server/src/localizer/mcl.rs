//! Monte-Carlo self-localization over (x, y, θ) (Göhring & Burkhard §III.B, after
//! Röfer & Jüngel): odometry motion model with noise, bearings of flag edges and goal
//! posts, flag distance, the goal's inscribed angle, and the distance and bearing to
//! the field's modeled ball once that is confident. Sensor resetting driven by the
//! short- and long-term average likelihood (w_fast / w_slow) recovers a kidnapped robot.

use super::motion::MotionNoise;
use super::{FrameContext, PoseBelief, SelfLocalizer};
use crate::ball::relations::{heading_from_post, inscribed_arc_point};
use crate::estimate::{BallEstimate, PoseEstimate, Quality, largest_eigenvalue};
use crate::frame::Frame;
use crate::particles::entropy::{POSE_CELL_THETA, POSE_CELL_XY};
use crate::particles::kld::{kld_particle_count, occupied_pose_cells};
use crate::particles::lanes;
use crate::particles::likelihood::robust_cost_z2_f32;
use crate::particles::noise::{LaneRng, fill_normals, gauss};
use crate::particles::resampling::{
    LikelihoodAverages, effective_sample_size, gather, reweight, systematic,
};
use crate::particles::scratch;
use crate::particles::summary::{
    find_modes, mean_shift, pose_entropy_bits, strided, weighted_covariance,
};
use locus_field::geometry::{Pose2, Rect, Vec2, normalize_angle, wrap_once};
use locus_field::map::FieldMap;
use locus_field::params::{check_non_negative, check_particles, check_unit_interval};
use locus_field::sensor_model::SensorModel;
use nalgebra::{Matrix3, Vector3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// MCL settings (`[mcl]` in the server config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MclParams {
    /// Most particles per robot (a lost or reset filter has this many).
    pub particles: usize,
    /// KLD-sampling (Fox 2003): at each resampling the filter keeps as many particles
    /// as the pose cells (0.1 m × 0.1 m × 10°, the entropy's) its belief occupies
    /// need for a histogram within `kld_epsilon` (Kullback-Leibler) of the posterior
    /// with confidence `kld_z` (a standard-normal quantile), between `min_particles`
    /// and `particles`. Off by default (`kld_epsilon = 0`: always `particles`): at
    /// ε = 0.15 a localized robot runs with ~100 particles at half the cost per frame,
    /// but the walking robot's RMSE grows from 0.040 to 0.062 m (README).
    pub kld_epsilon: f64,
    pub kld_z: f64,
    pub min_particles: usize,
    /// Resample when the effective sample size falls below this share of the particles.
    pub resample_below_ess: f64,
    /// EMA rates of the short- and long-term average likelihood.
    pub alpha_fast: f64,
    pub alpha_slow: f64,
    /// Most particles replaced per update by sensor resetting.
    pub max_reset_fraction: f64,
    /// Sensor resetting starts once w_fast < reset_ratio · w_slow (a dead band, so the
    /// normal ups and downs of the likelihood do not scatter a localized filter).
    pub reset_ratio: f64,
    /// Average per-observation likelihood of a localized filter; w_slow starts here, so
    /// a filter that starts (or is reset) lost fills its particles from the observations.
    pub expected_likelihood: f64,
    /// Jitter after resampling, m and rad.
    pub roughening_m: f64,
    pub roughening_rad: f64,
    /// Use the field's modeled ball as a landmark.
    pub use_modeled_ball: bool,
    /// ... once its dominant mode's σ (m, larger axis) is at most this,
    pub ball_max_sigma_m: f64,
    /// ... and the dominant mode holds at least this share of the ball belief,
    pub ball_min_mode_weight: f64,
    /// ... and a relation updated it at most this long before the frame, s (a ball
    /// nobody has seen for a while may have been kicked away),
    pub ball_max_age_s: f64,
    /// ... and, when this is above 0, its σ is at most this multiple of the spread of
    /// the robot's own position belief (σ along the larger axis of all its particles
    /// before the frame's percepts), unless the robot saw fewer than two landmarks in
    /// the last 30 frames (one landmark leaves a circle of poses) or a frame's
    /// landmarks contradicted its particles in the last 30 (a carried robot, sure and
    /// wrong): a robot
    /// its landmarks already localize gains little from the ball, one just kicked pulls
    /// it off, and a pose that leaned on the ball cannot give the ball model the
    /// robot's own percept. 0 turns it off (always lean on a confident, fresh ball).
    /// Over seeds 1–10 of `locus sim match`, 0.1 (the default) halves the fused ball's
    /// error while seen (0.20 → 0.10 m, the own-ball relation's covariance then
    /// 0.08 m; README, simulator).
    pub ball_max_sigma_vs_pose: f64,
    /// Mean-shift radius of the dominant pose cluster, m.
    pub cluster_radius_m: f64,
}

impl Default for MclParams {
    fn default() -> Self {
        Self {
            particles: 300,
            kld_epsilon: 0.0,
            kld_z: 2.326,
            min_particles: 100,
            resample_below_ess: 0.5,
            alpha_fast: 0.2,
            alpha_slow: 0.01,
            max_reset_fraction: 0.3,
            reset_ratio: 0.5,
            expected_likelihood: 0.3,
            roughening_m: 0.02,
            roughening_rad: 0.01,
            use_modeled_ball: true,
            ball_max_sigma_m: 0.25,
            ball_min_mode_weight: 0.6,
            ball_max_age_s: 0.5,
            ball_max_sigma_vs_pose: 0.1,
            cluster_radius_m: 0.5,
        }
    }
}

impl MclParams {
    pub fn validate(&self) -> Result<(), String> {
        check_particles("mcl", self.particles)?;
        if self.kld_epsilon > 0.0
            && (self.min_particles == 0 || self.min_particles > self.particles)
        {
            return Err(
                "mcl.min_particles must be in [1, mcl.particles] with KLD-sampling on".into(),
            );
        }
        check_unit_interval(
            "mcl",
            &[
                ("resample_below_ess", self.resample_below_ess),
                ("alpha_fast", self.alpha_fast),
                ("alpha_slow", self.alpha_slow),
                ("max_reset_fraction", self.max_reset_fraction),
                ("reset_ratio", self.reset_ratio),
                ("expected_likelihood", self.expected_likelihood),
                ("ball_min_mode_weight", self.ball_min_mode_weight),
            ],
        )?;
        check_non_negative(
            "mcl",
            &[
                ("kld_epsilon", self.kld_epsilon),
                ("kld_z", self.kld_z),
                ("roughening_m", self.roughening_m),
                ("roughening_rad", self.roughening_rad),
                ("ball_max_sigma_m", self.ball_max_sigma_m),
                ("ball_max_sigma_vs_pose", self.ball_max_sigma_vs_pose),
                ("ball_max_age_s", self.ball_max_age_s),
                ("cluster_radius_m", self.cluster_radius_m),
            ],
        )?;
        Ok(())
    }
}

/// Angle error via the exact identity tan(e/2) = cross / (|r| + dot) for a unit
/// direction `(c, s)` and a vector `r`: 2·tan(e/2) equals e to 0.3 % for |e| < 0.2 rad
/// and grows without bound toward e = ±π, so no atan2 is needed per particle.
#[inline]
fn angle_error(c: f32, s: f32, rx: f32, ry: f32, r_norm: f32) -> f32 {
    let cross = c * ry - s * rx;
    let dot = c * rx + s * ry;
    let den = r_norm + dot;
    // A select rather than an early return, so loops over particles vectorize.
    let e = 2.0 * cross / den.max(1e-30);
    if den <= 1e-12 { 1e6 } else { e }
}

/// What a percept says about the distance to its target, in the form whose noise does
/// not depend on the hypothesis, so every particle is weighed with the σ its own
/// predicted distance implies and no normalization is needed.
#[derive(Debug, Clone, Copy)]
enum DistanceCue {
    None,
    /// A distance with an absolute σ (the modeled ball: its σ is mostly the ball
    /// model's own uncertainty): z = (r − d) / σ.
    Absolute {
        d: f64,
        inv_sigma: f64,
    },
    /// A distance with a σ proportional to the distance (Table 1): the error of
    /// ln(r / d) has σ = the relative σ whatever r is.
    Relative {
        d: f64,
        inv_rel: f64,
    },
    /// A beacon sized by its angular width w: w = 2·asin(R / r) has the σ of two edges.
    Width {
        width: f64,
        radius: f64,
        inv_sigma_w: f64,
    },
}

/// ln(r / d) as 2·atanh(u), u = (r − d)/(r + d): within the outlier gate (|u| < 0.3)
/// the series to u⁵ is good to 1e-4, and it needs no libm call per particle.
#[inline(always)]
fn log_ratio(r: f32, d: f32) -> f32 {
    let u = (r - d) / (r + d).max(1e-9);
    let u2 = u * u;
    2.0 * u * (1.0 + u2 * (1.0 / 3.0 + u2 * 0.2))
}

/// The angular width 2·asin(R / r) of a cylinder of radius R at distance r; for
/// q = R/r ≤ 0.2 the series to q⁵ is good to 1e-6 rad (nearer: clamped at q = 1).
#[inline(always)]
fn angular_width(radius: f32, r: f32) -> f32 {
    let q = radius / r.max(radius);
    let q2 = q * q;
    2.0 * q * (1.0 + q2 * (1.0 / 6.0 + q2 * 0.075))
}

/// The bearing part of a point observation.
#[derive(Debug, Clone, Copy)]
struct BearingCue {
    target: Vec2,
    cos_b: f64,
    sin_b: f64,
    sigma_b: f64,
}

impl BearingCue {
    /// Adds to `cost[i]` the cost of the bearing and of the distance error `zd(r)` for
    /// every pose of a block (`PoseBlock`); generic in `zd`, so every kind of distance
    /// cue gets its own loop.
    #[inline(always)]
    fn weigh(&self, poses: &PoseBlock, cost: &mut [f32], zd: impl Fn(f32) -> f32) {
        let (tx, ty) = (self.target.x as f32, self.target.y as f32);
        let (cos_b, sin_b) = (self.cos_b as f32, self.sin_b as f32);
        let inv_sigma_b = (1.0 / self.sigma_b) as f32;
        for (i, cost) in cost.iter_mut().enumerate().take(poses.len) {
            let (fx, fy) = (tx - poses.x[i], ty - poses.y[i]);
            let (c, s) = (poses.c[i], poses.s[i]);
            let (rx, ry) = (c * fx + s * fy, -s * fx + c * fy);
            let r = (rx * rx + ry * ry).sqrt();
            let za = angle_error(cos_b, sin_b, rx, ry, r) * inv_sigma_b;
            let zd = zd(r);
            *cost += robust_cost_z2_f32(za * za) + robust_cost_z2_f32(zd * zd);
        }
    }
}

/// One observation in a form that is cheap to evaluate for every particle.
#[derive(Debug, Clone, Copy)]
enum Observation {
    /// Bearing (as a unit direction in the robot frame) to a field point, and what the
    /// percept says about its distance.
    Point {
        target: Vec2,
        cos_b: f64,
        sin_b: f64,
        sigma_b: f64,
        distance: DistanceCue,
    },
    /// The inscribed angle γ between two posts (left − right bearing).
    Inscribed {
        left: Vec2,
        right: Vec2,
        cos_g: f64,
        sin_g: f64,
        sigma: f64,
    },
}

/// Turns headings `ts` (with their cosines `cs` and sines `ss`) by the small turns
/// `dts`, leaving those of |dt| ≥ `SMALL_TURN_RAD` as they are: cosine and sine are
/// rotated with the Taylor series of the turn (error below 1e-10 for |dt| < 0.2 rad)
/// instead of recomputed, which was a tenth of an update. Branch-free, in the same
/// multiversioned build as `observation_costs` (the same bits in every version).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn turn_small(ts: &mut [f64], cs: &mut [f64], ss: &mut [f64], dts: &[f64]) {
    let n = dts.len().min(ts.len()).min(cs.len()).min(ss.len());
    let (ts, cs, ss, dts) = (&mut ts[..n], &mut cs[..n], &mut ss[..n], &dts[..n]);
    for i in 0..n {
        let (t, c, s, dt) = (ts[i], cs[i], ss[i], dts[i]);
        // Multiplications by the reciprocals: a division by 12, 30, … is not
        // turned into one by the compiler (not exact), and five of them per
        // particle were most of this loop.
        let d2 = dt * dt;
        let cd = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)));
        let sd =
            dt * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))));
        let (c2, s2) = (c * cd - s * sd, s * cd + c * sd);
        // One Newton step back onto the unit circle keeps rounding from piling up.
        let k = 1.5 - 0.5 * (c2 * c2 + s2 * s2);
        // θ is in (−π, π] and the turn small: one wrap at most.
        let wrapped = wrap_once(t + dt);
        let small = dt.abs() < SMALL_TURN_RAD;
        cs[i] = if small { c2 * k } else { c };
        ss[i] = if small { s2 * k } else { s };
        ts[i] = if small { wrapped } else { t };
    }
}

/// Subtracts every observation's cost from `out[i]` for every pose (`xs`, `ys`,
/// heading cos/sin `cs`, `ss`), in f32 blocks of `COST_BLOCK` poses (`PoseBlock`),
/// compiled for AVX-512, AVX2 or the baseline, whichever the CPU has (no fused
/// operations: the same bits in every version).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn observation_costs(
    observations: &[Observation],
    xs: &[f64],
    ys: &[f64],
    cs: &[f64],
    ss: &[f64],
    out: &mut [f64],
) {
    let n = out
        .len()
        .min(xs.len())
        .min(ys.len())
        .min(cs.len())
        .min(ss.len());
    let mut poses = PoseBlock::default();
    for start in (0..n).step_by(COST_BLOCK) {
        let end = (start + COST_BLOCK).min(n);
        poses.load(
            &xs[start..end],
            &ys[start..end],
            &cs[start..end],
            &ss[start..end],
        );
        let mut cost = [0.0f32; COST_BLOCK];
        let cost = &mut cost[..end - start];
        for o in observations {
            match *o {
                Observation::Point {
                    target,
                    cos_b,
                    sin_b,
                    sigma_b,
                    distance,
                } => {
                    // One tight loop per kind of distance cue, so each vectorizes.
                    let bearing = BearingCue {
                        target,
                        cos_b,
                        sin_b,
                        sigma_b,
                    };
                    match distance {
                        DistanceCue::None => bearing.weigh(&poses, cost, |_| 0.0),
                        DistanceCue::Absolute { d, inv_sigma } => {
                            let (d, inv_sigma) = (d as f32, inv_sigma as f32);
                            bearing.weigh(&poses, cost, |r| (r - d) * inv_sigma)
                        }
                        DistanceCue::Relative { d, inv_rel } => {
                            let (d, inv_rel) = (d as f32, inv_rel as f32);
                            bearing.weigh(&poses, cost, |r| log_ratio(r, d) * inv_rel)
                        }
                        DistanceCue::Width {
                            width,
                            radius,
                            inv_sigma_w,
                        } => {
                            let (width, radius) = (width as f32, radius as f32);
                            let inv_sigma_w = inv_sigma_w as f32;
                            bearing.weigh(&poses, cost, |r| {
                                (angular_width(radius, r) - width) * inv_sigma_w
                            })
                        }
                    }
                }
                Observation::Inscribed {
                    left,
                    right,
                    cos_g,
                    sin_g,
                    sigma,
                } => {
                    let (lx0, ly0) = (left.x as f32, left.y as f32);
                    let (rx0, ry0) = (right.x as f32, right.y as f32);
                    let (cos_g, sin_g) = (cos_g as f32, sin_g as f32);
                    let inv_sigma = (1.0 / sigma) as f32;
                    for (i, c) in cost.iter_mut().enumerate() {
                        let (x, y) = (poses.x[i], poses.y[i]);
                        let (lx, ly) = (lx0 - x, ly0 - y);
                        let (qx, qy) = (rx0 - x, ry0 - y);
                        let (dot, cross) = (qx * lx + qy * ly, qx * ly - qy * lx);
                        let norm = (dot * dot + cross * cross).sqrt();
                        let z = angle_error(cos_g, sin_g, dot, cross, norm) * inv_sigma;
                        *c += robust_cost_z2_f32(z * z);
                    }
                }
            }
        }
        for (o, &c) in out[start..end].iter_mut().zip(cost.iter()) {
            *o -= f64::from(c);
        }
    }
}

/// Particles per block of `observation_costs`.
const COST_BLOCK: usize = 64;

/// A block of poses in f32 for `observation_costs`: the costs need no more (an f32
/// position is good to 0.5 µm on the field, a z-score to 1e-7), and f32 lanes hold
/// twice the particles, and divide and take roots several times as fast, as f64's
/// (the division and square root per observation and particle were most of the
/// sensor update).
struct PoseBlock {
    x: [f32; COST_BLOCK],
    y: [f32; COST_BLOCK],
    c: [f32; COST_BLOCK],
    s: [f32; COST_BLOCK],
    len: usize,
}

impl Default for PoseBlock {
    fn default() -> Self {
        Self {
            x: [0.0; COST_BLOCK],
            y: [0.0; COST_BLOCK],
            c: [1.0; COST_BLOCK],
            s: [0.0; COST_BLOCK],
            len: 0,
        }
    }
}

impl PoseBlock {
    /// Takes up to `COST_BLOCK` poses (x, y, cos θ, sin θ).
    #[inline(always)]
    fn load(&mut self, xs: &[f64], ys: &[f64], cs: &[f64], ss: &[f64]) {
        let n = COST_BLOCK
            .min(xs.len())
            .min(ys.len())
            .min(cs.len())
            .min(ss.len());
        for i in 0..n {
            self.x[i] = xs[i] as f32;
            self.y[i] = ys[i] as f32;
            self.c[i] = cs[i] as f32;
            self.s[i] = ss[i] as f32;
        }
        self.len = n;
    }
}

pub struct Mcl {
    params: MclParams,
    noise: MotionNoise,
    carpet: Rect,
    xs: Vec<f64>,
    ys: Vec<f64>,
    ts: Vec<f64>,
    /// cos θ and sin θ of every particle, kept with `ts` so the sensor update needs
    /// no trigonometry per particle.
    cs: Vec<f64>,
    ss: Vec<f64>,
    ws: Vec<f64>,
    averages: LikelihoodAverages,
    rng: SmallRng,
    /// The motion noise's and roughening's generator (`fill_normals`).
    noise_rng: LaneRng,
    estimate: PoseEstimate,
    observations: Vec<Observation>,
    /// Sensor-reset candidates: pose and cumulative weight.
    candidates: Vec<(Pose2, f64)>,
    /// Updates since the last sensor reset.
    since_reset: u32,
    /// Reset to a given pose and not updated since.
    started_localized: bool,
    /// The modeled ball was good enough to localize against in the last frame.
    ball_usable: bool,
    /// Whether the last of `observations` is the modeled ball, and whether it stays.
    ball_cue: BallCue,
    /// The frame count (`frames`) when a frame's landmarks last contradicted the
    /// particles.
    contradicted_at: Option<u64>,
    /// Frames applied, and the landmarks seen with the frame count when each was last
    /// seen (kept only while `ball_max_sigma_vs_pose` is on).
    frames: u64,
    landmarks_seen: Vec<(Seen, u64)>,
}

/// The warm-started cluster must hold this share of the weight to be taken.
const WARM_START_SHARE: f64 = 0.6;

/// After a sensor reset the filter counts as recovering for this many updates (1 s at
/// 30 Hz): it neither uses the modeled ball nor lets its ball percepts become
/// relations, which after a kidnapping would lock in a wrong pose through the ball.
const RECOVERY_UPDATES: u32 = 30;
/// A reset of at least this share of the largest one starts the recovery window.
const RECOVERY_RESET_SHARE: f64 = 0.5;

/// Turns below this use the rotated cosine and sine (`Mcl::turn_range`), rad.
const SMALL_TURN_RAD: f64 = 0.2;

/// Particles per chunk of `Mcl::move_with_noise` (their draws live on the stack).
const NOISE_CHUNK: usize = 64;

/// Candidate reset poses per seen landmark (about 0.1 m apart on a 2 m circle).
const RESET_CANDIDATES: usize = 128;
/// Jitter of a drawn reset pose, m.
const RESET_JITTER_M: f64 = 0.04;

impl Mcl {
    pub fn new(
        params: MclParams,
        noise: MotionNoise,
        carpet: Rect,
        seed: u64,
        initial: Option<PoseBelief>,
    ) -> Self {
        let n = params.particles;
        let mut rng = SmallRng::seed_from_u64(seed);
        let noise_rng = LaneRng::from_rng(&mut rng);
        let mut m = Self {
            params,
            noise,
            carpet,
            xs: vec![0.0; n],
            ys: vec![0.0; n],
            ts: vec![0.0; n],
            cs: vec![1.0; n],
            ss: vec![0.0; n],
            ws: vec![1.0 / n as f64; n],
            averages: LikelihoodAverages::default(),
            rng,
            noise_rng,
            estimate: PoseEstimate {
                pose: Pose2::default(),
                covariance: Matrix3::identity(),
                entropy_bits: 0.0,
                quality: Quality::Unknown,
            },
            observations: Vec::new(),
            candidates: Vec::new(),
            since_reset: RECOVERY_UPDATES,
            started_localized: false,
            ball_usable: false,
            ball_cue: BallCue::Absent,
            contradicted_at: None,
            frames: 0,
            landmarks_seen: Vec::new(),
        };
        m.reset(initial);
        m
    }

    fn randomize(&mut self, i: usize) {
        let c = self.carpet;
        self.xs[i] = self.rng.random_range(c.x_min..c.x_max);
        self.ys[i] = self.rng.random_range(c.y_min..c.y_max);
        let t = self.rng.random_range(-PI..PI);
        self.set_theta(i, t);
    }

    /// Turns particles `start..start + dts.len()` by `dts` (`turn_small`), then
    /// recomputes the rare large turns.
    fn turn_range(&mut self, start: usize, dts: &[f64]) {
        let end = start + dts.len();
        turn_small(
            &mut self.ts[start..end],
            &mut self.cs[start..end],
            &mut self.ss[start..end],
            dts,
        );
        for (i, &dt) in (start..end).zip(dts) {
            if dt.abs() >= SMALL_TURN_RAD {
                self.set_theta(i, self.ts[i] + dt);
            }
        }
    }

    /// Moves every particle by `step(self, i, draws)` (its new x, y and its turn), with
    /// three standard normal draws per particle taken in particle order, as a
    /// per-particle loop would take them. A chunk's draws and turns live on the stack,
    /// and each chunk is turned in one loop.
    fn move_with_noise(&mut self, step: impl Fn(&Self, usize, &[f64]) -> (f64, f64, f64)) {
        let n = self.xs.len();
        let mut draws = [0.0; 3 * NOISE_CHUNK];
        let mut turns = [0.0; NOISE_CHUNK];
        for start in (0..n).step_by(NOISE_CHUNK) {
            let len = NOISE_CHUNK.min(n - start);
            fill_normals(&mut self.noise_rng, &mut draws[..3 * len]);
            for (k, g) in draws[..3 * len].chunks_exact(3).enumerate() {
                let i = start + k;
                let (x, y, turn) = step(self, i, g);
                (self.xs[i], self.ys[i], turns[k]) = (x, y, turn);
            }
            self.turn_range(start, &turns[..len]);
        }
    }

    /// Sets particle `i`'s heading (wrapped) with its cosine and sine.
    #[inline]
    fn set_theta(&mut self, i: usize, theta: f64) {
        let t = normalize_angle(theta);
        self.ts[i] = t;
        (self.ss[i], self.cs[i]) = t.sin_cos();
    }

    fn motion(&mut self, frame: &Frame) {
        let odo = frame.odometry;
        let (st, sr) = self.noise.sigmas(&odo);
        let c = self.carpet;
        self.move_with_noise(|m, i, g| {
            let (dx, dy) = (odo.dx + st * g[0], odo.dy + st * g[1]);
            let (cos, sin) = (m.cs[i], m.ss[i]);
            (
                (m.xs[i] + cos * dx - sin * dy).clamp(c.x_min, c.x_max),
                (m.ys[i] + sin * dx + cos * dy).clamp(c.y_min, c.y_max),
                odo.dtheta + sr * g[2],
            )
        });
    }

    /// The frame's percepts as observations.
    fn observations(
        &mut self,
        frame: &Frame,
        map: &FieldMap,
        sm: &SensorModel,
        ball: &BallEstimate,
    ) {
        self.observations.clear();
        for f in &frame.flags {
            let target = map.landmarks[f.landmark].pos();
            let b = f.bearing();
            self.observations.push(Observation::Point {
                target,
                cos_b: b.cos(),
                sin_b: b.sin(),
                // The centre bearing is the mean of two edges.
                sigma_b: sm.flag.angle_sigma_rad / std::f64::consts::SQRT_2,
                distance: if f.width_derived {
                    DistanceCue::Width {
                        width: normalize_angle(f.left_bearing - f.right_bearing),
                        radius: map.landmarks[f.landmark].radius,
                        inv_sigma_w: 1.0 / (std::f64::consts::SQRT_2 * sm.edge_sigma()),
                    }
                } else {
                    DistanceCue::Relative {
                        d: f.distance,
                        inv_rel: sm.flag.reference_distance_m / sm.flag.distance_sigma_m,
                    }
                },
            });
        }
        for g in &frame.goals {
            let goal = &map.goals[g.goal];
            for (post, bearing) in [
                (goal.left(), g.left_post_bearing),
                (goal.right(), g.right_post_bearing),
            ] {
                if let Some(b) = bearing {
                    self.observations.push(Observation::Point {
                        target: post,
                        cos_b: b.cos(),
                        sin_b: b.sin(),
                        sigma_b: sm.goal.angle_sigma_rad,
                        distance: DistanceCue::None,
                    });
                }
            }
            if let (Some(l), Some(r)) = (g.left_post_bearing, g.right_post_bearing) {
                let gamma = normalize_angle(l - r);
                self.observations.push(Observation::Inscribed {
                    left: goal.left(),
                    right: goal.right(),
                    cos_g: gamma.cos(),
                    sin_g: gamma.sin(),
                    // Errors common to the image cancel in a difference.
                    sigma: sm
                        .goal_ball
                        .angle_sigma_rad
                        .max(sm.goal.angle_sigma_rad / 2.0),
                });
            }
        }
        if self.params.ball_max_sigma_vs_pose > 0.0 {
            self.note_landmarks(frame);
        }
        self.ball_usable = self.params.use_modeled_ball
            && modeled_ball_usable(ball, &self.params, frame.capture_time_us);
        self.ball_cue = BallCue::Absent;
        if let (Some(percept), true) = (frame.ball, self.ball_usable)
            && self.since_reset >= RECOVERY_UPDATES
        {
            self.ball_cue = if self.ball_knows_more(ball) {
                BallCue::Weighed
            } else {
                BallCue::UnlessLandmarksAgree
            };
            let sigma_ball = largest_eigenvalue(&ball.covariance).max(0.0).sqrt();
            let d = percept.distance;
            let sd = sm
                .ball_distance_sigma(d, percept.width_derived)
                .hypot(sigma_ball);
            let sb = sm.ball.angle_sigma_rad.hypot(sigma_ball / d.max(0.1));
            self.observations.push(Observation::Point {
                target: ball.position,
                cos_b: percept.bearing.cos(),
                sin_b: percept.bearing.sin(),
                sigma_b: sb,
                distance: DistanceCue::Absolute {
                    d,
                    inv_sigma: 1.0 / sd,
                },
            });
        }
    }

    /// Log-likelihoods of this frame's observations for the poses (x, y, cos θ, sin θ)
    /// given as arrays, one observation at a time: branch-free inner loops the compiler
    /// vectorizes. Used for the sensor-reset candidates (the particles' go through
    /// `frame_costs`).
    fn log_likelihoods(&self, xs: &[f64], ys: &[f64], cs: &[f64], ss: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.resize(xs.len(), 0.0);
        observation_costs(&self.observations, xs, ys, cs, ss, out);
    }

    /// Candidate poses for sensor resetting with their weights: points on every seen
    /// flag's distance circle and every seen goal's inscribed-angle arc, each headed by
    /// that landmark's bearing, weighted by all of this frame's observations — with
    /// two landmarks in view the weights pick out the poses that fit both.
    fn reset_candidates(&mut self, frame: &Frame, map: &FieldMap) {
        self.candidates.clear();
        let offset = self.rng.random::<f64>();
        for f in &frame.flags {
            let centre = map.landmarks[f.landmark].pos();
            let d = f.distance.max(0.05);
            for k in 0..RESET_CANDIDATES {
                let a = (k as f64 + offset) * std::f64::consts::TAU / RESET_CANDIDATES as f64;
                let p = centre + Vec2::new(a.cos(), a.sin()) * d;
                let theta = normalize_angle(heading_from_post(p, centre, f.bearing()));
                self.candidates.push((Pose2::new(p.x, p.y, theta), 0.0));
            }
        }
        for g in &frame.goals {
            let goal = &map.goals[g.goal];
            let (Some(l), Some(r)) = (g.left_post_bearing, g.right_post_bearing) else {
                continue;
            };
            let gamma = normalize_angle(l - r);
            if gamma <= 1e-3 {
                continue;
            }
            for k in 1..=RESET_CANDIDATES {
                let p = inscribed_arc_point(goal.left(), goal.right(), gamma, k, RESET_CANDIDATES);
                let theta = heading_from_post(p, goal.left(), l);
                self.candidates.push((Pose2::new(p.x, p.y, theta), 0.0));
            }
        }
        let carpet = self.carpet;
        self.candidates
            .retain(|(p, _)| carpet.contains(p.position()));
        let xs: Vec<f64> = self.candidates.iter().map(|c| c.0.x).collect();
        let ys: Vec<f64> = self.candidates.iter().map(|c| c.0.y).collect();
        let (ss, cs): (Vec<f64>, Vec<f64>) =
            self.candidates.iter().map(|c| c.0.theta.sin_cos()).unzip();
        let mut log_w = Vec::new();
        self.log_likelihoods(&xs, &ys, &cs, &ss, &mut log_w);
        let mut max = f64::NEG_INFINITY;
        for (c, lw) in self.candidates.iter_mut().zip(log_w) {
            c.1 = lw;
            max = max.max(lw);
        }
        let mut total = 0.0;
        for c in &mut self.candidates {
            total += (c.1 - max).exp();
            c.1 = total;
        }
    }

    /// A reset pose drawn from the candidates by weight, jittered by about one
    /// candidate spacing.
    fn draw_candidate(&mut self, sm: &SensorModel) -> Option<Pose2> {
        let total = self.candidates.last()?.1;
        if total.is_nan() || total <= 0.0 {
            return None;
        }
        let u = self.rng.random::<f64>() * total;
        let k = self.candidates.partition_point(|c| c.1 < u);
        let p = self.candidates.get(k)?.0;
        let (jx, jy) = (gauss(&mut self.rng), gauss(&mut self.rng));
        let jt = gauss(&mut self.rng);
        Some(Pose2::new(
            p.x + RESET_JITTER_M * jx,
            p.y + RESET_JITTER_M * jy,
            normalize_angle(p.theta + sm.flag.angle_sigma_rad.max(0.01) * jt),
        ))
    }

    /// Systematic resampling to as many particles as KLD-sampling asks for, then
    /// roughening.
    fn resample(&mut self) {
        let most = self.params.particles;
        let (mut picks, mut spare) = (scratch::borrow(), scratch::borrow());
        systematic(&self.ws, most, &mut self.rng, &mut picks);
        let n = self.kld_count(&picks);
        if n < picks.len() {
            systematic(&self.ws, n, &mut self.rng, &mut picks);
        }
        for v in [
            &mut self.xs,
            &mut self.ys,
            &mut self.ts,
            &mut self.cs,
            &mut self.ss,
        ] {
            gather(v, &picks, &mut spare);
        }
        let (rm, rr) = (self.params.roughening_m, self.params.roughening_rad);
        self.move_with_noise(|m, i, g| (m.xs[i] + rm * g[0], m.ys[i] + rm * g[1], rr * g[2]));
        self.ws.clear();
        self.ws.resize(n, 1.0 / n as f64);
    }

    /// The particles KLD-sampling asks for, from the pose cells the resampled set
    /// `picks` (drawn at the largest count) occupies.
    fn kld_count(&self, picks: &[usize]) -> usize {
        let p = &self.params;
        if p.kld_epsilon <= 0.0 {
            return p.particles;
        }
        let cells = occupied_pose_cells(
            &self.xs,
            &self.ys,
            &self.ts,
            picks,
            POSE_CELL_XY,
            POSE_CELL_THETA,
        );
        kld_particle_count(cells, p.kld_epsilon, p.kld_z, p.min_particles, p.particles)
    }

    fn summarize(&mut self) {
        let n = self.xs.len();
        let total: f64 = self.ws.iter().sum::<f64>().max(1e-300);
        // A tracking filter's cluster is where it was: mean shift from the last
        // estimate, and the full mode search only when that holds too little weight.
        let mut members = scratch::borrow();
        let warm = self.estimate.quality != Quality::Unknown && {
            let start = self.estimate.pose.position();
            let (_, weight) = mean_shift(
                &self.xs,
                &self.ys,
                &self.ws,
                start,
                self.params.cluster_radius_m,
                &mut members,
                None,
            );
            weight / total >= WARM_START_SHARE
        };
        if !warm {
            let modes = find_modes(
                &self.xs,
                &self.ys,
                &self.ws,
                0.2,
                self.params.cluster_radius_m,
                1,
                0.0,
            );
            members.clear();
            match modes.first() {
                Some(m) => members.extend_from_slice(&m.members),
                None => members.extend(0..n),
            }
        }
        // The weighted moments in independent lanes (`lanes::sum_over`).
        let (xs, ys, ts, cs, ss, ws) = (&self.xs, &self.ys, &self.ts, &self.cs, &self.ss, &self.ws);
        let [w, wx, wy, wsin, wcos] = lanes::sum_over(&members, |i| {
            let wi = ws[i];
            [wi, wi * xs[i], wi * ys[i], wi * ss[i], wi * cs[i]]
        });
        let w = w.max(1e-300);
        let (mx, my) = (wx / w, wy / w);
        let mt = wsin.atan2(wcos);
        let [cxx, cxy, cxt, cyy, cyt, ctt] = lanes::sum_over(&members, |i| {
            let wi = ws[i];
            let (dx, dy, dt) = (xs[i] - mx, ys[i] - my, wrap_once(ts[i] - mt));
            let (wdx, wdy) = (wi * dx, wi * dy);
            [
                wdx * dx,
                wdx * dy,
                wdx * dt,
                wdy * dy,
                wdy * dt,
                wi * dt * dt,
            ]
        });
        let cov = Matrix3::new(cxx, cxy, cxt, cxy, cyy, cyt, cxt, cyt, ctt) / w;
        // Particles outside the dominant cluster make the belief multi-modal: the
        // estimate is no better than the share of weight it holds.
        let share: f64 = w / total;
        let quality = if share < 0.5 {
            Quality::Unknown
        } else {
            Quality::from_covariance(&cov)
        };
        self.estimate = PoseEstimate {
            pose: Pose2::new(mx, my, mt),
            covariance: cov,
            entropy_bits: self.entropy_bits(),
            quality,
        };
    }

    fn entropy_bits(&self) -> f64 {
        pose_entropy_bits(
            &self.xs,
            &self.ys,
            &self.ts,
            &self.ws,
            POSE_CELL_XY,
            POSE_CELL_THETA,
        )
    }
}

/// The modeled ball is confident and fresh enough for a frame captured at
/// `capture_time_us` to localize against.
pub fn modeled_ball_usable(ball: &BallEstimate, params: &MclParams, capture_time_us: u64) -> bool {
    let fresh = ball
        .observed_at_us
        .is_none_or(|t| capture_time_us.saturating_sub(t) as f64 <= params.ball_max_age_s * 1e6);
    fresh && ball_is_confident(ball, params)
}

/// The modeled ball is trustworthy enough to localize against.
pub fn ball_is_confident(ball: &BallEstimate, params: &MclParams) -> bool {
    ball.available
        && ball
            .modes
            .first()
            .is_some_and(|m| m.weight >= params.ball_min_mode_weight)
        && largest_eigenvalue(&ball.covariance).sqrt() <= params.ball_max_sigma_m
}

/// −2 ln of the likelihood, averaged over the particles (weights `ws`), of the
/// observations whose log-likelihood per particle is `log_l`: the observations'
/// squared z-score as the whole belief predicts it.
fn predictive_z2(ws: &[f64], log_l: &[f64]) -> f64 {
    let (_, best) = lanes::min_max(log_l);
    let [sum, total] = weighted_likelihood_sums(ws, log_l, best);
    if !(sum > 0.0 && total > 0.0) {
        return f64::INFINITY;
    }
    -2.0 * (best + (sum / total).ln())
}

/// Σ wᵢ·exp(lᵢ − `best`) and Σ wᵢ for `predictive_z2`: the exp in f32
/// (`lanes::exp_f32`; 3e-7 relative is plenty for a threshold), particles far below
/// the best (e^−60) as good as 0; multiversioned so the exps run in vector lanes.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn weighted_likelihood_sums(ws: &[f64], log_l: &[f64], best: f64) -> [f64; 2] {
    const W: usize = lanes::VECTOR_WIDTH;
    let n = ws.len().min(log_l.len());
    let (mut sum, mut total) = ([0.0; W], [0.0; W]);
    let mut add = |k: usize, w: f64, l: f64| {
        sum[k] += w * f64::from(lanes::exp_f32((l - best).max(-60.0) as f32));
        total[k] += w;
    };
    let whole = n - n % W;
    for (w8, l8) in ws[..whole]
        .chunks_exact(W)
        .zip(log_l[..whole].chunks_exact(W))
    {
        for k in 0..W {
            add(k, w8[k], l8[k]);
        }
    }
    for (&w, &l) in ws[whole..n].iter().zip(&log_l[whole..n]) {
        add(0, w, l);
    }
    [sum.iter().sum(), total.iter().sum()]
}

/// A frame's landmarks agree with the particles while their predictive z² per
/// observation is at most this. An observation is a bearing with its distance (2
/// degrees of freedom: χ²₂ exceeds 9 with probability 1.1 %), a goal post's bearing or
/// the angle between two posts (1 each: a looser test for goals).
const LANDMARKS_AGREE_Z2: f64 = 9.0;

/// The modeled ball among a frame's observations (`Mcl::ball_cue`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BallCue {
    /// Not observed: no percept, or the ball is not usable, or the filter recovers.
    Absent,
    /// The last observation, weighed.
    Weighed,
    /// The last observation, left out unless the frame's landmarks contradict the
    /// particles (`ball_max_sigma_vs_pose`: the ball knows no more than the robot).
    UnlessLandmarksAgree,
}

/// A landmark a robot saw, for `Mcl::landmarks_seen`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Seen {
    Flag(usize),
    Goal(usize),
}

/// A landmark counts as recently seen for this many frames (1 s at 30 Hz, 6 s at
/// 5 Hz).
const RECENT_LANDMARK_FRAMES: u64 = 30;

impl Mcl {
    /// `ball_max_sigma_vs_pose`: whether the modeled ball may tell this robot more than
    /// it knows (always, with the option off). One landmark cannot localize a robot (a
    /// circle of poses): with fewer than two seen recently the ball is its second one,
    /// whatever its own belief's spread; and a robot whose landmarks contradicted its
    /// particles in the last 30 frames may have been carried, so it asks the ball too.
    fn ball_knows_more(&self, ball: &BallEstimate) -> bool {
        let ratio = self.params.ball_max_sigma_vs_pose;
        if ratio == 0.0 {
            return true;
        }
        let contradicted = self
            .contradicted_at
            .is_some_and(|at| self.frames - at < RECENT_LANDMARK_FRAMES);
        self.landmarks_seen.len() < 2
            || contradicted
            || largest_eigenvalue(&ball.covariance).max(0.0).sqrt()
                <= ratio * self.position_spread()
    }

    /// The particles' log-likelihoods of this frame's observations into `log_w`. With
    /// `ball_max_sigma_vs_pose` on, the modeled ball is left out (popped from
    /// `observations`) when it knows no more than the robot — unless the frame's
    /// landmarks disagree with the particles: a robot carried away is sure and wrong,
    /// and the ball is what tells it.
    fn frame_costs(&mut self, log_w: &mut Vec<f64>) {
        let (xs, ys, cs, ss) = (&self.xs, &self.ys, &self.cs, &self.ss);
        log_w.clear();
        log_w.resize(xs.len(), 0.0);
        let optional = self.ball_cue == BallCue::UnlessLandmarksAgree;
        let landmarks = self.observations.len() - usize::from(optional);
        observation_costs(&self.observations[..landmarks], xs, ys, cs, ss, log_w);
        if !optional {
            return;
        }
        let landmarks_disagree =
            landmarks > 0 && predictive_z2(&self.ws, log_w) > LANDMARKS_AGREE_Z2 * landmarks as f64;
        if landmarks_disagree {
            self.contradicted_at = Some(self.frames);
            observation_costs(&self.observations[landmarks..], xs, ys, cs, ss, log_w);
        } else {
            self.observations.pop();
            self.ball_cue = BallCue::Absent;
            self.ball_usable = false;
        }
    }

    /// Counts this frame and marks the landmarks it shows as seen now; forgets those
    /// not seen for `RECENT_LANDMARK_FRAMES` frames.
    fn note_landmarks(&mut self, frame: &Frame) {
        self.frames += 1;
        let now = self.frames;
        let seen = frame
            .flags
            .iter()
            .map(|f| Seen::Flag(f.landmark))
            .chain(frame.goals.iter().map(|g| Seen::Goal(g.goal)));
        for key in seen {
            match self.landmarks_seen.iter_mut().find(|(k, _)| *k == key) {
                Some(entry) => entry.1 = now,
                None => self.landmarks_seen.push((key, now)),
            }
        }
        self.landmarks_seen
            .retain(|(_, at)| now - at < RECENT_LANDMARK_FRAMES);
    }

    /// σ along the larger axis of the whole particle set's positions (not only the
    /// dominant cluster's: a robot that knows only its distance to one flag has
    /// particles all along that circle, each cluster of them tight).
    fn position_spread(&self) -> f64 {
        weighted_covariance(&self.xs, &self.ys, &self.ws)
            .map_or(f64::INFINITY, |c| largest_eigenvalue(&c).max(0.0).sqrt())
    }
}

impl SelfLocalizer for Mcl {
    fn apply(&mut self, frame: &Frame, ctx: &FrameContext<'_>) {
        self.motion(frame);
        self.observations(frame, ctx.map, ctx.sensor_model, ctx.ball);
        if !self.observations.is_empty() {
            let n = self.xs.len();
            let mut log_w = scratch::borrow();
            self.frame_costs(&mut log_w);
            if self.observations.is_empty() {
                // Only the modeled ball, and the robot knows more than it.
                drop(log_w);
                self.summarize();
                return;
            }
            let w_avg = reweight(&mut self.ws, &log_w, self.observations.len());
            drop(log_w);
            let p = &self.params;
            // A filter started at a given pose is not lost: its long-term average
            // starts at what it measures, not at the converged level.
            let expected = if self.started_localized {
                0.0
            } else {
                p.expected_likelihood
            };
            self.started_localized = false;
            self.averages
                .update(w_avg, p.alpha_fast, p.alpha_slow, expected);
            if effective_sample_size(&self.ws) < self.params.resample_below_ess * n as f64 {
                self.resample();
            }
            // Resampling may have changed the count (KLD-sampling).
            let n = self.xs.len();
            let reset = self
                .averages
                .reset_fraction(self.params.reset_ratio, self.params.max_reset_fraction);
            let n_reset = (reset * n as f64).round() as usize;
            if n_reset > 0 {
                self.reset_candidates(frame, ctx.map);
            }
            // A large reset means the filter was lost; the small ones of a tracking
            // filter do not count.
            if reset >= RECOVERY_RESET_SHARE * self.params.max_reset_fraction {
                self.since_reset = 0;
            } else {
                self.since_reset = self.since_reset.saturating_add(1);
            }
            for _ in 0..n_reset {
                let i = self.rng.random_range(0..n);
                match self.draw_candidate(ctx.sensor_model) {
                    Some(p) if self.carpet.contains(p.position()) => {
                        self.xs[i] = p.x;
                        self.ys[i] = p.y;
                        self.set_theta(i, p.theta);
                    }
                    _ => self.randomize(i),
                }
                self.ws[i] = 1.0 / n as f64;
            }
            if n_reset > 0 {
                let total: f64 = self.ws.iter().sum();
                self.ws.iter_mut().for_each(|w| *w /= total);
            }
        }
        self.summarize();
    }

    fn estimate(&self) -> PoseEstimate {
        self.estimate
    }

    fn reset(&mut self, pose: Option<PoseBelief>) {
        // The robot may have been carried: what it saw before counts no more.
        self.landmarks_seen.clear();
        self.contradicted_at = None;
        // A reset filter starts with all its particles; resampling adapts the count.
        let n = self.params.particles;
        for v in [
            &mut self.xs,
            &mut self.ys,
            &mut self.ts,
            &mut self.cs,
            &mut self.ss,
            &mut self.ws,
        ] {
            v.resize(n, 0.0);
        }
        // A belief that is not positive definite (validated ones are) samples its
        // diagonal.
        let factor = pose.map(|p| {
            p.cholesky_factor().unwrap_or_else(|| {
                Matrix3::from_diagonal(&p.covariance.diagonal().map(|v| v.max(0.0).sqrt()))
            })
        });
        for i in 0..n {
            match (pose, factor) {
                (Some(p), Some(l)) => {
                    let z = Vector3::new(
                        gauss(&mut self.rng),
                        gauss(&mut self.rng),
                        gauss(&mut self.rng),
                    );
                    let d = l * z;
                    self.xs[i] = p.pose.x + d.x;
                    self.ys[i] = p.pose.y + d.y;
                    self.set_theta(i, p.pose.theta + d.z);
                }
                _ => self.randomize(i),
            }
            self.ws[i] = 1.0 / n as f64;
        }
        self.averages.restart();
        self.started_localized = pose.is_some();
        self.since_reset = RECOVERY_UPDATES;
        self.summarize();
    }

    fn leans_on_modeled_ball(&self) -> bool {
        self.ball_usable
    }

    fn recovering(&self) -> bool {
        self.since_reset < RECOVERY_UPDATES
    }

    fn sample_particles(&self, n: usize) -> Vec<(Pose2, f64)> {
        strided(self.xs.len(), n)
            .map(|i| (Pose2::new(self.xs[i], self.ys[i], self.ts[i]), self.ws[i]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_turns_keep_cosine_and_sine_exact() {
        let mut m = Mcl::new(
            MclParams::default(),
            MotionNoise::default(),
            locus_field::presets::four_legged_2005().carpet,
            1,
            None,
        );
        // Particle 0 only turns a little each time (the rotated cosine and sine),
        // particle 1 often by more (recomputed), the others not at all.
        let n = m.ts.len();
        let before = m.ts.clone();
        let mut total = [m.ts[0], m.ts[1]];
        for k in 0..10_000 {
            let small = 0.19 * ((k as f64) * 0.37).sin();
            let large = 0.6 * ((k as f64) * 0.11).cos();
            let mut dts = vec![0.0; n];
            (dts[0], dts[1]) = (small, large);
            m.turn_range(0, &dts);
            total[0] += small;
            total[1] += large;
        }
        for (i, total) in total.into_iter().enumerate() {
            let t = normalize_angle(total);
            assert!((m.ts[i] - t).abs() < 1e-9, "particle {i}");
            assert!((m.cs[i] - t.cos()).abs() < 1e-9 && (m.ss[i] - t.sin()).abs() < 1e-9);
        }
        assert_eq!(m.ts[2..], before[2..]);
    }
    use crate::frame::{FlagPercept, GoalPercept};
    use locus_field::geometry::Odometry;
    use locus_field::presets::four_legged_2005;

    #[test]
    fn angle_error_matches_atan2_for_small_errors() {
        for e in [-0.2f64, -0.05, 0.0, 0.01, 0.1, 0.2] {
            let b = 0.7;
            let r = 2.5;
            let (rx, ry) = (r * (b + e).cos(), r * (b + e).sin());
            let got = f64::from(angle_error(
                b.cos() as f32,
                b.sin() as f32,
                rx as f32,
                ry as f32,
                r as f32,
            ));
            assert!((got - e).abs() <= 0.004 * e.abs() + 1e-6, "{e}: {got}");
        }
        // Behind the robot the error is huge, not small.
        assert!(angle_error(1.0, 0.0, -1.0, 1e-9, 1.0).abs() > 100.0);
    }

    fn exact_frame(map: &FieldMap, pose: &Pose2, sequence: u64, odometry: Odometry) -> Frame {
        let flags = (0..map.landmarks.len())
            .filter_map(|i| FlagPercept::seen_from(map, pose, i))
            .collect();
        let goals = (0..map.goals.len())
            .map(|g| GoalPercept {
                goal: g,
                left_post_bearing: Some(pose.bearing_to(map.goals[g].left())),
                right_post_bearing: Some(pose.bearing_to(map.goals[g].right())),
            })
            .filter(|g| {
                normalize_angle(g.left_post_bearing.unwrap() - g.right_post_bearing.unwrap()) > 0.0
            })
            .collect();
        Frame {
            sequence,
            odometry,
            flags,
            goals,
            ..Default::default()
        }
    }

    /// With `ball_max_sigma_vs_pose` set (the default), a robot whose particles already
    /// agree on its position and that sees two landmarks does not lean on a confident
    /// modeled ball, while one whose particles are spread over the carpet, or that sees
    /// no landmark, or whose particles are tight at a pose its landmarks contradict (it
    /// was carried), does; off (0), all lean on it.
    #[test]
    fn the_modeled_ball_is_used_only_by_a_robot_less_sure_than_it() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let truth = Pose2::new(0.4, -0.6, 0.3);
        let ball_at = Vec2::new(1.0, -0.2);
        let mut ball = BallEstimate::unavailable();
        ball.available = true;
        ball.position = ball_at;
        ball.covariance = nalgebra::Matrix2::identity() * 0.05f64.powi(2);
        ball.modes = vec![crate::estimate::BallMode {
            position: ball_at,
            covariance: ball.covariance,
            weight: 1.0,
        }];
        ball.observed_at_us = Some(0);
        let ctx = FrameContext {
            map: &map,
            sensor_model: &sm,
            ball: &ball,
        };
        let rel = ball_at - truth.position();
        let ball_only = Frame {
            sequence: 1,
            ball: Some(crate::frame::BallPercept {
                bearing: normalize_angle(rel.y.atan2(rel.x) - truth.theta),
                distance: rel.norm(),
                width_derived: false,
            }),
            ..Default::default()
        };
        let with_flags = Frame {
            flags: (0..2)
                .map(|i| FlagPercept::seen_from(&map, &truth, i).expect("flag in view"))
                .collect(),
            ..ball_only.clone()
        };
        let leans = |ratio: f64, start: Option<PoseBelief>, frame: &Frame| {
            let params = MclParams {
                ball_max_sigma_vs_pose: ratio,
                ..MclParams::default()
            };
            let mut mcl = Mcl::new(params, MotionNoise::default(), map.carpet, 3, start);
            mcl.apply(frame, &ctx);
            mcl.leans_on_modeled_ball()
        };
        let tight = || Some(PoseBelief::from_sigmas("start", truth, 0.02, 0.02).expect("sigmas"));
        let on = MclParams::default().ball_max_sigma_vs_pose;
        assert!(on > 0.0, "the default is on");
        assert!(
            !leans(on, tight(), &with_flags),
            "a localized robot leaned on the ball"
        );
        assert!(
            leans(on, None, &with_flags),
            "a lost robot did not lean on the ball"
        );
        assert!(
            leans(on, tight(), &ball_only),
            "a robot without two landmarks did not lean on the ball"
        );
        let carried = Pose2::new(truth.x - 1.2, truth.y + 0.7, truth.theta + 0.8);
        let sure_and_wrong =
            Some(PoseBelief::from_sigmas("start", carried, 0.02, 0.02).expect("sigmas"));
        assert!(
            leans(on, sure_and_wrong, &with_flags),
            "a carried robot did not lean on the ball"
        );
        // Frames later without a landmark: the carried robot still asks the ball, the
        // localized one still does not.
        let then_ball_only = |start: Option<PoseBelief>| {
            let mut mcl = Mcl::new(
                MclParams::default(),
                MotionNoise::default(),
                map.carpet,
                3,
                start,
            );
            mcl.apply(&with_flags, &ctx);
            mcl.apply(&ball_only, &ctx);
            mcl.leans_on_modeled_ball()
        };
        assert!(then_ball_only(sure_and_wrong), "the carried robot forgot");
        assert!(
            !then_ball_only(tight()),
            "the localized robot leaned on the ball"
        );
        assert!(
            leans(0.0, tight(), &with_flags),
            "off, the localized robot should lean on it"
        );
    }

    #[test]
    fn global_localization_from_exact_landmarks() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let ball = BallEstimate::unavailable();
        let ctx = FrameContext {
            map: &map,
            sensor_model: &sm,
            ball: &ball,
        };
        let mut mcl = Mcl::new(
            MclParams::default(),
            MotionNoise::default(),
            map.carpet,
            3,
            None,
        );
        assert_eq!(mcl.estimate().quality, Quality::Unknown);
        let truth = Pose2::new(0.4, -0.6, 0.3);
        for k in 0..40 {
            mcl.apply(&exact_frame(&map, &truth, k, Odometry::default()), &ctx);
        }
        let e = mcl.estimate();
        assert!(
            (e.pose.position() - truth.position()).norm() < 0.1,
            "{:?}",
            e.pose
        );
        assert!(
            normalize_angle(e.pose.theta - truth.theta).abs() < 0.05,
            "{:?}",
            e.pose
        );
        assert_ne!(e.quality, Quality::Unknown);
    }

    /// KLD-sampling: a lost filter keeps every particle while its belief is spread,
    /// shrinks toward `min_particles` once it has converged (and still localizes),
    /// and has all of them again after a reset; off (the default) it never changes.
    #[test]
    fn kld_sampling_adapts_the_particle_count_to_the_belief() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let ball = BallEstimate::unavailable();
        let ctx = FrameContext {
            map: &map,
            sensor_model: &sm,
            ball: &ball,
        };
        let truth = Pose2::new(0.4, -0.6, 0.3);
        let kld = MclParams {
            kld_epsilon: 0.15,
            ..MclParams::default()
        };
        let count = |m: &Mcl| m.sample_particles(usize::MAX).len();
        for (params, adapts) in [(kld, true), (MclParams::default(), false)] {
            let mut mcl = Mcl::new(params, MotionNoise::default(), map.carpet, 3, None);
            assert_eq!(count(&mcl), params.particles);
            let mut counts = Vec::new();
            for k in 0..60 {
                mcl.apply(&exact_frame(&map, &truth, k, Odometry::default()), &ctx);
                counts.push(count(&mcl));
            }
            let e = mcl.estimate();
            assert!((e.pose.position() - truth.position()).norm() < 0.1, "{e:?}");
            let last = *counts.last().unwrap();
            if adapts {
                assert!(
                    last < params.particles / 2 && last >= params.min_particles,
                    "{counts:?}"
                );
            } else {
                assert!(counts.iter().all(|&c| c == params.particles));
            }
            mcl.reset(None);
            assert_eq!(count(&mcl), params.particles);
        }
        // More than `particles` at least is a mistake only with KLD-sampling on.
        let few = MclParams {
            particles: 50,
            ..MclParams::default()
        };
        assert!(few.validate().is_ok());
        assert!(
            MclParams {
                kld_epsilon: 0.15,
                ..few
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn cheap_distance_cues_match_the_exact_formulas() {
        for (r, d) in [(2.0f64, 2.0f64), (2.4, 2.0), (1.5, 2.0), (3.0, 4.0)] {
            let exact: f64 = (r / d).ln();
            let got = f64::from(log_ratio(r as f32, d as f32));
            assert!((got - exact).abs() < 2e-4, "{r} {d}");
        }
        for r in [0.3, 0.5, 1.0, 4.0] {
            let exact = 2.0 * (0.05f64 / r).asin();
            let got = f64::from(angular_width(0.05, r as f32));
            assert!((got - exact).abs() < 1e-6, "{r}");
        }
    }
}
