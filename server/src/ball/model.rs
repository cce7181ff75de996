//! The shared ball model of one field (Göhring & Burkhard §III.A): a particle filter
//! over the ball's position and velocity, fed by the percept relations of every robot
//! of the field. Sensor fusion: every relation reweights the same particle set.
//!
//! Beyond the paper: a rolling ball with constant rolling deceleration, frames applied
//! at their capture time (late frames up to `max_frame_age_s` are weighted at the
//! ball position retrodicted to their capture time), and sensor resetting from the
//! relations' loci driven by the short/long-term average likelihood.

use crate::ball::laplace::ModeInformation;
use crate::ball::relations::{Locus, Relation};
use crate::ball::track::BallTrack;
use crate::estimate::BallEstimate;
use crate::particles::entropy::BALL_CELL_XY;
use crate::particles::kld::{kld_particle_count, occupied_cells};
use crate::particles::likelihood::robust_cost_z2;
use crate::particles::noise::process_noise;
use crate::particles::resampling::{
    LikelihoodAverages, effective_sample_size, gather, reweight, systematic,
};
use crate::particles::scratch;
use crate::particles::summary::{ball_estimate, strided};
use locus_field::geometry::{Rect, Vec2};
use locus_field::motion::roll;
use locus_field::params::{check_non_negative, check_particles, check_unit_interval};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Ball filter settings (`[ball_model]` in the server config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BallModelParams {
    /// Particles of the model; with KLD-sampling the most, which a spread or
    /// multi-modal belief keeps.
    pub particles: usize,
    /// KLD-sampling (Fox 2003; 0: off, always `particles`): each resampling keeps as
    /// many particles as the occupied ball cells need for a histogram within this
    /// Kullback–Leibler distance of the posterior. A converged ball needs far fewer
    /// than a lost one.
    pub kld_epsilon: f64,
    /// Confidence of that bound, a standard-normal quantile (2.326: 99 %).
    pub kld_z: f64,
    /// The fewest particles KLD-sampling keeps (at most `particles`: a smaller filter
    /// keeps all of its own).
    pub min_particles: usize,
    /// Rolling deceleration, m/s².
    pub deceleration_mps2: f64,
    /// Random walk of the velocity, m/s per √s.
    pub velocity_noise: f64,
    /// Random walk of the position, m per √s.
    pub position_noise: f64,
    /// Jitter added after resampling, m and m/s.
    pub roughening_m: f64,
    pub roughening_mps: f64,
    /// Share of new particles (at start and on injection) that move with a random
    /// velocity; the rest are still, or (injected while the ball rolls) drawn around
    /// the velocity of the dominant mode's Kalman track.
    pub moving_fraction: f64,
    /// Acceleration noise of the dominant mode's Kalman track, m/s².
    pub track_accel_sigma: f64,
    /// Largest speed of a new moving particle, m/s.
    pub max_initial_speed: f64,
    /// Share of particles replaced every update: uniform over the carpet.
    pub random_fraction: f64,
    /// Resample when the effective sample size falls below this share of the particles.
    pub resample_below_ess: f64,
    /// Share of particles replaced every update by samples from the relations' loci, so
    /// a second consistent place is never lost for want of particles there.
    pub locus_fraction: f64,
    /// Most particles replaced by samples from the relations' loci when the average
    /// likelihood drops (w_fast < reset_ratio · w_slow).
    pub max_reset_fraction: f64,
    /// Resetting starts when the short-term average likelihood falls below this share
    /// of the long-term one: one outlier image (all its relations off together) must
    /// not scatter a converged ball over its loci.
    pub reset_ratio: f64,
    /// Average per-relation likelihood of a converged filter; w_slow starts here, so
    /// the first frames fill the particle set from their loci.
    pub expected_likelihood: f64,
    /// EMA rates of the short- and long-term average likelihood.
    pub alpha_fast: f64,
    pub alpha_slow: f64,
    /// Frames older than this (behind the newest applied frame) are not used, s.
    pub max_frame_age_s: f64,
    /// The robots of a field share one clock for the ball. A frame captured more than
    /// this before or after the ball's clock restarts that clock at its own capture
    /// time (predicting the ball by at most this much), so one robot with a wrong or
    /// reset clock cannot freeze the shared ball for the others, s. At least
    /// `max_frame_age_s`.
    pub max_clock_skew_s: f64,
    /// Modes below this weight are not reported.
    pub mode_weight_threshold: f64,
    /// Mean-shift radius of a mode, m.
    pub mode_radius_m: f64,
    /// A robot's own ball percept becomes a relation when its pose σ_xy and σ_θ are
    /// at most these.
    pub own_ball_max_sigma_xy: f64,
    pub own_ball_max_sigma_theta: f64,
}

impl Default for BallModelParams {
    fn default() -> Self {
        Self {
            particles: 1000,
            kld_epsilon: 0.05,
            kld_z: 2.326,
            min_particles: 500,
            deceleration_mps2: 0.4,
            velocity_noise: 0.3,
            position_noise: 0.02,
            roughening_m: 0.008,
            roughening_mps: 0.02,
            moving_fraction: 0.2,
            track_accel_sigma: 0.03,
            max_initial_speed: 2.0,
            random_fraction: 0.005,
            resample_below_ess: 0.5,
            locus_fraction: 0.02,
            max_reset_fraction: 0.2,
            reset_ratio: 0.5,
            expected_likelihood: 0.5,
            alpha_fast: 0.2,
            alpha_slow: 0.02,
            max_frame_age_s: 0.5,
            max_clock_skew_s: 2.0,
            mode_weight_threshold: 0.05,
            mode_radius_m: 0.3,
            own_ball_max_sigma_xy: 0.15,
            own_ball_max_sigma_theta: 0.1,
        }
    }
}

impl BallModelParams {
    pub fn validate(&self) -> Result<(), String> {
        check_particles("ball_model", self.particles)?;
        if self.kld_epsilon > 0.0 && self.min_particles == 0 {
            return Err("ball_model.min_particles must be at least 1 with KLD-sampling on".into());
        }
        check_non_negative(
            "ball_model",
            &[
                ("deceleration_mps2", self.deceleration_mps2),
                ("velocity_noise", self.velocity_noise),
                ("position_noise", self.position_noise),
                ("roughening_m", self.roughening_m),
                ("roughening_mps", self.roughening_mps),
                ("max_initial_speed", self.max_initial_speed),
                ("kld_epsilon", self.kld_epsilon),
                ("kld_z", self.kld_z),
                ("max_frame_age_s", self.max_frame_age_s),
                ("max_clock_skew_s", self.max_clock_skew_s),
                ("track_accel_sigma", self.track_accel_sigma),
                ("mode_radius_m", self.mode_radius_m),
                ("own_ball_max_sigma_xy", self.own_ball_max_sigma_xy),
                ("own_ball_max_sigma_theta", self.own_ball_max_sigma_theta),
            ],
        )?;
        check_unit_interval(
            "ball_model",
            &[
                ("moving_fraction", self.moving_fraction),
                ("random_fraction", self.random_fraction),
                ("resample_below_ess", self.resample_below_ess),
                ("locus_fraction", self.locus_fraction),
                ("max_reset_fraction", self.max_reset_fraction),
                ("reset_ratio", self.reset_ratio),
                ("expected_likelihood", self.expected_likelihood),
                ("alpha_fast", self.alpha_fast),
                ("alpha_slow", self.alpha_slow),
                ("mode_weight_threshold", self.mode_weight_threshold),
            ],
        )?;
        if !(self.max_clock_skew_s >= self.max_frame_age_s && self.max_clock_skew_s.is_finite()) {
            return Err("ball_model.max_clock_skew_s must be finite and >= max_frame_age_s".into());
        }
        Ok(())
    }
}

/// One frame's relations, for `BallModel::update_batch`.
pub struct FrameRelations<'a> {
    pub relations: &'a [Relation],
    /// Capture time on the common clock, µs.
    pub capture_us: u64,
    /// When the server received the frame, µs.
    pub receive_us: u64,
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateOutcome {
    Applied,
    /// No relation in the frame.
    NothingToApply,
    /// The frame was older than `max_frame_age_s`.
    TooOld,
}

pub struct BallModel {
    params: BallModelParams,
    carpet: Rect,
    xs: Vec<f64>,
    ys: Vec<f64>,
    vxs: Vec<f64>,
    vys: Vec<f64>,
    /// Normalized importance weights, kept across updates until resampling.
    ws: Vec<f64>,
    /// Capture time (µs) the particles describe; None before the first relation.
    time_us: Option<u64>,
    last_update_us: u64,
    averages: LikelihoodAverages,
    rng: SmallRng,
    /// Relations applied so far.
    relations_applied: u64,
    /// The estimate after the last applied update.
    current: BallEstimate,
    /// Kalman track of the dominant mode: the reported velocity and the velocity
    /// proposal of new particles.
    track: BallTrack,
    /// The dominant mode's information from the relations: its reported covariance.
    information: ModeInformation,
}

/// Draws of a point on a circle locus before the last one is taken as it is.
const ARC_DRAWS: usize = 8;

/// The track reports its velocity after this many fixes.
const TRACK_MIN_UPDATES: u32 = 5;
/// The track starts when the dominant mode has this weight and at most this
/// position variance (m², trace).
const TRACK_START_WEIGHT: f64 = 0.5;
const TRACK_START_VARIANCE: f64 = 0.02;
/// The mode at the track stays the reported one while it has this share of the
/// heaviest mode's weight.
const TRACK_RIVAL_SHARE: f64 = 0.5;
/// A rolling track counts only while the particles near it move along with it at
/// no less than this share of its speed.
const TRACK_AGREEMENT: f64 = 0.5;

/// Positions `p` outside [`lo`, `hi`] go to the bound they crossed, and their
/// velocities `v` turn back at half speed.
fn bounce_into(p: &mut [f64], v: &mut [f64], lo: f64, hi: f64) {
    for (x, vx) in p.iter_mut().zip(v.iter_mut()) {
        let inside = x.clamp(lo, hi);
        *vx *= if inside == *x { 1.0 } else { -0.5 };
        *x = inside;
    }
}

impl BallModel {
    pub fn new(params: BallModelParams, carpet: Rect, seed: u64) -> Self {
        let n = params.particles;
        let mut m = Self {
            params,
            carpet,
            xs: vec![0.0; n],
            ys: vec![0.0; n],
            vxs: vec![0.0; n],
            vys: vec![0.0; n],
            ws: vec![1.0 / n as f64; n],
            time_us: None,
            last_update_us: 0,
            averages: LikelihoodAverages::default(),
            rng: SmallRng::seed_from_u64(seed),
            relations_applied: 0,
            current: BallEstimate::unavailable(),
            track: BallTrack::default(),
            information: ModeInformation::default(),
        };
        for i in 0..n {
            m.randomize(i);
        }
        m
    }

    /// Restarts the particles around a saved estimate (a server restart): positions
    /// drawn from its position and covariance (at least the mode radius, as the ball
    /// may have moved), velocities as for new particles. The robot clocks after the
    /// restart set the model's time again.
    pub fn restart_around(&mut self, estimate: &BallEstimate) {
        let c = estimate.covariance;
        let floor = self.params.mode_radius_m * self.params.mode_radius_m;
        let sx = c[(0, 0)].max(floor).sqrt();
        let sy = c[(1, 1)].max(floor).sqrt();
        for i in 0..self.xs.len() {
            let (gx, gy) = (self.gauss(), self.gauss());
            self.xs[i] =
                (estimate.position.x + sx * gx).clamp(self.carpet.x_min, self.carpet.x_max);
            self.ys[i] =
                (estimate.position.y + sy * gy).clamp(self.carpet.y_min, self.carpet.y_max);
            (self.vxs[i], self.vys[i]) = self.new_velocity(None);
        }
        let n = self.ws.len() as f64;
        self.ws.fill(1.0 / n);
        self.time_us = None;
        self.last_update_us = estimate.last_update_us;
        self.averages.restart();
        self.track = BallTrack::default();
        self.information.reset();
        self.current = estimate.clone();
    }

    /// The velocity of a new particle: random, or else still or (`track`: injected
    /// while the ball rolls) drawn around the track's velocity with σ `track.1`.
    fn new_velocity(&mut self, track: Option<(Vec2, f64)>) -> (f64, f64) {
        let u = self.rng.random::<f64>();
        if u >= self.params.moving_fraction {
            // A rolling ball's track takes the still particles' share: a still
            // particle placed on this frame's locus would keep up with a rolling ball
            // for a few frames and win against the moving ones.
            if let Some((v, sigma)) = track {
                let (g1, g2) = (self.gauss(), self.gauss());
                return (v.x + sigma * g1, v.y + sigma * g2);
            }
            return (0.0, 0.0);
        }
        let speed = self.params.max_initial_speed * self.rng.random::<f64>().sqrt();
        let dir = self
            .rng
            .random_range(-std::f64::consts::PI..std::f64::consts::PI);
        (speed * dir.cos(), speed * dir.sin())
    }

    /// Particle `i` anywhere on the carpet.
    fn randomize(&mut self, i: usize) {
        let c = self.carpet;
        self.xs[i] = self.rng.random_range(c.x_min..c.x_max);
        self.ys[i] = self.rng.random_range(c.y_min..c.y_max);
        (self.vxs[i], self.vys[i]) = self.new_velocity(None);
    }

    #[inline(always)]
    fn gauss(&mut self) -> f64 {
        crate::particles::noise::gauss(&mut self.rng)
    }

    /// Particle `i` drawn from a relation's locus, σ-blurred (a Gaussian locus: from
    /// its own Gaussian).
    fn place_on_locus(
        &mut self,
        i: usize,
        relation: &Relation,
        track: Option<(Vec2, f64)>,
    ) -> bool {
        let p = match &relation.locus {
            Locus::Circle {
                centre,
                radius,
                viewpoint,
                ..
            } => {
                // On the arc the robot's standing allows: a point whose robot would be
                // off the carpet is kept with its likelihood, so new particles do not
                // make a mode there for the summary right after they join.
                let mut p = *centre;
                for _ in 0..ARC_DRAWS {
                    let a = self
                        .rng
                        .random_range(-std::f64::consts::PI..std::f64::consts::PI);
                    p = centre + Vec2::new(a.cos(), a.sin()) * *radius;
                    let keep = viewpoint.as_ref().is_none_or(|v| {
                        self.rng.random::<f64>() < (-robust_cost_z2(v.z2(*centre, p))).exp()
                    });
                    if keep {
                        break;
                    }
                }
                p
            }
            Locus::Point(p) => *p,
            Locus::Gaussian(g) => {
                // Drawn from the relation's own Gaussian, not blurred round by σ.
                let (ga, gc) = (self.gauss(), self.gauss());
                return self.place_at(i, g.at_sigmas(ga, gc), track);
            }
            Locus::Polyline(line) => {
                let count = line.valid.iter().filter(|v| **v).count();
                if count == 0 {
                    return false;
                }
                let k = self.rng.random_range(0..count);
                match line.valid_points().nth(k) {
                    Some(p) => p,
                    None => return false,
                }
            }
        };
        let (gx, gy) = (self.gauss(), self.gauss());
        let q = p + Vec2::new(gx, gy) * relation.sigma;
        self.place_at(i, q, track)
    }

    /// Particle `i` at `q` with a new velocity, unless `q` is off the carpet.
    fn place_at(&mut self, i: usize, q: Vec2, track: Option<(Vec2, f64)>) -> bool {
        if !self.carpet.contains(q) {
            return false;
        }
        self.xs[i] = q.x;
        self.ys[i] = q.y;
        (self.vxs[i], self.vys[i]) = self.new_velocity(track);
        true
    }

    /// Moves every particle `dt` s forward: rolling plus random walk.
    fn predict(&mut self, dt: f64) {
        let a = self.params.deceleration_mps2;
        // Noise grows with √dt, capped so a long silence does not scatter the ball.
        let sq = dt.min(1.0).sqrt();
        let (sp, sv) = (
            self.params.position_noise * sq,
            self.params.velocity_noise * sq,
        );
        self.information.predict(sp * sp);
        // The generator in a local (its state stays in registers; the same draws in
        // the same order).
        let mut rng = self.rng.clone();
        let (xs, ys, vxs, vys) = (&mut self.xs, &mut self.ys, &mut self.vxs, &mut self.vys);
        for i in 0..xs.len() {
            let (x, y, vx, vy) = roll(xs[i], ys[i], vxs[i], vys[i], dt, a);
            let (n1, n2) = (process_noise(&mut rng), process_noise(&mut rng));
            xs[i] = x + sp * n1;
            ys[i] = y + sp * n2;
            // A still ball stays still; a rolling one wanders in velocity.
            if vx != 0.0 || vy != 0.0 {
                let (n3, n4) = (process_noise(&mut rng), process_noise(&mut rng));
                vxs[i] = vx + sv * n3;
                vys[i] = vy + sv * n4;
            }
        }
        self.rng = rng;
        self.keep_on_carpet();
    }

    /// Puts particles that left the carpet back on its edge, bouncing their velocity
    /// across it at half speed. One pass without branches over every particle (a
    /// particle on the carpet keeps its position and velocity bit for bit).
    fn keep_on_carpet(&mut self) {
        let c = self.carpet;
        bounce_into(&mut self.xs, &mut self.vxs, c.x_min, c.x_max);
        bounce_into(&mut self.ys, &mut self.vys, c.y_min, c.y_max);
    }

    /// Systematic resampling to as many particles as KLD-sampling asks for, then
    /// roughening so copies spread out.
    fn resample(&mut self) {
        let most = self.params.particles;
        let (mut picks, mut spare) = (scratch::borrow(), scratch::borrow());
        systematic(&self.ws, most, &mut self.rng, &mut picks);
        let n = self.kld_count(&picks);
        if n < picks.len() {
            systematic(&self.ws, n, &mut self.rng, &mut picks);
        }
        for v in [&mut self.xs, &mut self.ys, &mut self.vxs, &mut self.vys] {
            gather(v, &picks, &mut spare);
        }
        self.ws.clear();
        self.ws.resize(n, 1.0 / n as f64);
        let (rm, rv) = (self.params.roughening_m, self.params.roughening_mps);
        self.information.predict(rm * rm);
        let mut rng = self.rng.clone();
        let (xs, ys, vxs, vys) = (&mut self.xs, &mut self.ys, &mut self.vxs, &mut self.vys);
        for i in 0..n {
            let (n1, n2) = (process_noise(&mut rng), process_noise(&mut rng));
            xs[i] += rm * n1;
            ys[i] += rm * n2;
            if vxs[i] != 0.0 || vys[i] != 0.0 {
                let (n3, n4) = (process_noise(&mut rng), process_noise(&mut rng));
                vxs[i] += rv * n3;
                vys[i] += rv * n4;
            }
        }
        self.rng = rng;
        self.keep_on_carpet();
    }

    /// The particles KLD-sampling asks for, from the ball cells the resampled set
    /// `picks` (drawn at the largest count) occupies.
    fn kld_count(&self, picks: &[usize]) -> usize {
        let p = &self.params;
        if p.kld_epsilon <= 0.0 {
            return p.particles;
        }
        let cells = occupied_cells(&self.xs, &self.ys, picks, BALL_CELL_XY);
        kld_particle_count(cells, p.kld_epsilon, p.kld_z, p.min_particles, p.particles)
    }

    /// Applies the relations of one frame captured at `capture_us` (common clock).
    pub fn update(
        &mut self,
        relations: &[Relation],
        capture_us: u64,
        receive_us: u64,
    ) -> UpdateOutcome {
        self.update_batch(&[FrameRelations {
            relations,
            capture_us,
            receive_us,
        }])
    }

    /// Applies the relations of frames that waited together in one pass: one
    /// prediction to the newest capture time, every frame's relations weighed at its
    /// own capture time (retrodicted like a late frame), one resampling, one summary.
    /// Frames whose capture times lie further apart than a late frame may be old go
    /// one after another instead, so the clock rules stay those of single frames.
    pub fn update_batch(&mut self, frames: &[FrameRelations<'_>]) -> UpdateOutcome {
        let mut frames: Vec<&FrameRelations<'_>> =
            frames.iter().filter(|f| !f.relations.is_empty()).collect();
        if frames.is_empty() {
            return UpdateOutcome::NothingToApply;
        }
        frames.sort_by_key(|f| f.capture_us);
        let spread_us =
            frames.last().map_or(0, |l| l.capture_us) - frames.first().map_or(0, |f| f.capture_us);
        if frames.len() > 1 && spread_us as f64 * 1e-6 > self.params.max_frame_age_s {
            let mut outcome = UpdateOutcome::NothingToApply;
            for f in frames {
                match self.update_batch(std::slice::from_ref(f)) {
                    UpdateOutcome::Applied => outcome = UpdateOutcome::Applied,
                    UpdateOutcome::TooOld if outcome == UpdateOutcome::NothingToApply => {
                        outcome = UpdateOutcome::TooOld
                    }
                    _ => {}
                }
            }
            return outcome;
        }
        let capture_us = frames.last().map_or(0, |f| f.capture_us);
        // Frames not older than the ball clock before this pass: each would have been
        // the newest one, and fed the track, had it come alone.
        let before = self.time_us;
        let now = self.time_us.unwrap_or(capture_us);
        let skew = self.params.max_clock_skew_s;
        let age = if capture_us >= now {
            let dt = (capture_us - now) as f64 * 1e-6;
            if dt > skew {
                // A clock far ahead: the ball clock restarts there, and the ball rolls
                // no further than `skew` (it has stopped by then at the usual speeds).
                self.track = BallTrack::default();
            }
            if dt > 0.0 {
                self.predict(dt.min(skew));
            }
            self.time_us = Some(capture_us);
            0.0
        } else {
            let age = (now - capture_us) as f64 * 1e-6;
            if age > skew {
                // A clock far behind (reset, or the ball clock was pushed ahead by
                // another robot's clock): restart the ball clock at this frame.
                self.track = BallTrack::default();
                self.time_us = Some(capture_us);
                0.0
            } else if age > self.params.max_frame_age_s {
                return UpdateOutcome::TooOld;
            } else {
                age
            }
        };

        let n = self.xs.len();
        let a = self.params.deceleration_mps2;
        // The ball clock now stands at the newest frame's capture time, or `age` after
        // it: each frame is as old as its capture time is behind the clock.
        let time = self.time_us.unwrap_or(capture_us);
        let frames: Vec<(&FrameRelations<'_>, f64)> = frames
            .into_iter()
            .map(|f| (f, time.saturating_sub(f.capture_us) as f64 * 1e-6))
            .filter(|(_, age)| *age <= self.params.max_frame_age_s)
            .collect();
        let mut log_w = scratch::borrow();
        log_w.resize(n, 0.0);
        let (mut late_xs, mut late_ys) = (scratch::borrow(), scratch::borrow());
        let mut relation_count = 0;
        for (frame, age) in &frames {
            // A late frame weighs the ball positions retrodicted to its capture time.
            let (px, py) = if *age > 0.0 {
                late_xs.clear();
                late_ys.clear();
                for i in 0..n {
                    let (x, y, _, _) =
                        roll(self.xs[i], self.ys[i], self.vxs[i], self.vys[i], -age, a);
                    late_xs.push(x);
                    late_ys.push(y);
                }
                (&late_xs[..], &late_ys[..])
            } else {
                (&self.xs[..], &self.ys[..])
            };
            for r in frame.relations {
                r.subtract_costs(px, py, &mut log_w);
            }
            relation_count += frame.relations.len();
        }
        let relations: Vec<&Relation> = frames
            .iter()
            .flat_map(|(f, _)| f.relations.iter())
            .collect();
        let receive_us = frames.iter().map(|(f, _)| f.receive_us).max().unwrap_or(0);
        let w_avg = reweight(&mut self.ws, &log_w, relation_count);
        drop((log_w, late_xs, late_ys));
        let p = &self.params;
        self.averages
            .update(w_avg, p.alpha_fast, p.alpha_slow, p.expected_likelihood);
        let resampled = effective_sample_size(&self.ws) < self.params.resample_below_ess * n as f64;
        if resampled {
            self.resample();
        }
        // Resampling may have changed the count (KLD-sampling).
        let n = self.xs.len();

        // Diversity: a few uniform particles always, and sensor resetting from the
        // relations' loci while the recent likelihood is below the long-term one.
        let reset = self
            .averages
            .reset_fraction(self.params.reset_ratio, self.params.max_reset_fraction);
        // New particles join with the average weight, which is only fair right after a
        // resampling (all weights equal); otherwise they would outweigh the set.
        let steady = if resampled {
            self.params.locus_fraction
        } else {
            0.0
        };
        let n_reset = ((reset + steady) * n as f64).round() as usize;
        let n_random = if resampled {
            (self.params.random_fraction * n as f64).round() as usize
        } else {
            0
        };
        // Only a rolling ball's track proposes velocities; for a still one the
        // random and still shares do better.
        let track = self
            .track
            .velocity()
            .filter(|_| self.track.moving())
            .map(|(v, cov)| {
                // At least a few cm/s of spread, so particles around the track compete.
                (v, (0.5 * cov.trace()).sqrt().max(0.03))
            });
        for _ in 0..n_reset {
            let i = self.rng.random_range(0..n);
            let r = relations[self.rng.random_range(0..relations.len())];
            if !self.place_on_locus(i, r, track) {
                self.randomize(i);
            }
            self.ws[i] = 1.0 / n as f64;
        }
        for _ in 0..n_random {
            let i = self.rng.random_range(0..n);
            self.randomize(i);
            self.ws[i] = 1.0 / n as f64;
        }
        if n_reset + n_random > 0 {
            let total = crate::particles::lanes::sum(&self.ws);
            self.ws.iter_mut().for_each(|w| *w /= total);
        }
        self.relations_applied += relation_count as u64;
        self.last_update_us = self.last_update_us.max(receive_us);
        self.current = self.summarize();
        self.current.observed_at_us = self.time_us;
        // The track starts on the particles' own agreement (their spread), as before
        // the reported covariance came from the relations' information.
        let settled = self.current.modes.first().is_some_and(|m| {
            m.weight >= TRACK_START_WEIGHT && m.covariance.trace() <= TRACK_START_VARIANCE
        });
        self.laplace_covariance(relations.iter().copied());
        let fresh: Vec<&FrameRelations<'_>> = frames
            .iter()
            .filter(|(f, age)| *age == 0.0 || before.is_none_or(|b| f.capture_us >= b))
            .map(|(f, _)| *f)
            .collect();
        if age == 0.0 && !fresh.is_empty() && (settled || self.track.started()) {
            for f in fresh {
                self.track.update(
                    f.relations,
                    f.capture_us.min(time),
                    self.current.position,
                    2.0 * self.params.mode_radius_m,
                    a,
                    self.params.track_accel_sigma,
                );
            }
            // A rolling ball: the track refines the dominant mode (whose mean also
            // counts the still particles the ball leaves behind), and a dominant mode
            // that flickers to a rival cluster for a frame does not move the reported
            // ball while the track's own mode is nearly as heavy. A still ball keeps
            // the particles' mode, which holds more than one frame's fix.
            if let Some((p, v)) = self.track.estimate(TRACK_MIN_UPDATES) {
                // The track's roll is reported only while the particles there move
                // along: a track can follow scattered fixes (one frame at one
                // intersection of the loci, the next at another) and see a still ball
                // roll. It keeps proposing its velocity to new particles meanwhile, so
                // a ball that does roll is soon followed by the particles too.
                let rolling = self.track.moving()
                    && self
                        .velocity_near(p)
                        .is_none_or(|vp| vp.dot(&v) >= TRACK_AGREEMENT * v.norm_squared());
                let top = self.current.modes.first().map_or(0.0, |m| m.weight);
                let near = self.current.modes.iter().position(|m| {
                    (m.position - p).norm() <= self.params.mode_radius_m
                        && m.weight >= TRACK_RIVAL_SHARE * top
                });
                // Without that, the particles' own velocity stays.
                if let Some(k) = near.filter(|_| rolling) {
                    self.current.modes.swap(0, k);
                    self.current.position = p;
                    self.current.covariance = self.current.modes[0].covariance;
                    self.current.velocity = v;
                }
            }
        }
        UpdateOutcome::Applied
    }

    /// Adds this frame's relations to the dominant mode's information and reports the
    /// covariance it implies (see `laplace`) plus the particles' spread (which alone
    /// resampling shrinks to the roughening; it still counts when the mode's particles
    /// spread over nearby hypotheses). Until the relations pin the mode in every
    /// direction the particles' spread stays alone.
    fn laplace_covariance<'r>(&mut self, relations: impl IntoIterator<Item = &'r Relation>) {
        let Some(top) = self.current.modes.first_mut() else {
            self.information.reset();
            return;
        };
        self.information
            .update(relations, top.position, self.params.mode_radius_m);
        if let Some(c) = self.information.covariance() {
            top.covariance += c;
            self.current.covariance = top.covariance;
        }
    }

    /// Weighted mean velocity of the particles within a mode radius of `p`; None when
    /// they hold less than `TRACK_START_WEIGHT` of the weight (too few to judge: a
    /// kicked ball runs ahead of its particles).
    fn velocity_near(&self, p: Vec2) -> Option<Vec2> {
        let r2 = self.params.mode_radius_m.powi(2);
        let near: Vec<usize> = (0..self.xs.len())
            .filter(|&i| (self.xs[i] - p.x).powi(2) + (self.ys[i] - p.y).powi(2) <= r2)
            .collect();
        let (v, w) = self.mean_velocity(&near);
        (w >= TRACK_START_WEIGHT).then_some(v)
    }

    /// The belief in summary form (dominant mode, all significant modes, entropy)
    /// after the last applied update.
    pub fn estimate(&self) -> BallEstimate {
        self.current.clone()
    }

    fn summarize(&self) -> BallEstimate {
        ball_estimate(
            &self.xs,
            &self.ys,
            &self.ws,
            self.params.mode_radius_m,
            self.params.mode_weight_threshold,
            self.last_update_us,
            |top| self.mean_velocity(&top.members).0,
        )
    }

    /// Weighted mean velocity of the particles `members` and their share of the
    /// (normalized) weight.
    fn mean_velocity(&self, members: &[usize]) -> (Vec2, f64) {
        let (ws, vxs, vys) = (&self.ws, &self.vxs, &self.vys);
        let [vx, vy, w] =
            crate::particles::lanes::sum_over(members, |i| [vxs[i] * ws[i], vys[i] * ws[i], ws[i]]);
        (Vec2::new(vx, vy) / w.max(1e-300), w)
    }

    /// Up to `n` particles (evenly strided) with their weights.
    pub fn sample(&self, n: usize) -> Vec<(Vec2, f64)> {
        strided(self.xs.len(), n)
            .map(|i| (Vec2::new(self.xs[i], self.ys[i]), self.ws[i]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ball::relations::GaussianLocus;
    use locus_field::presets::four_legged_2005;

    /// A rolling ball seen every 33 ms, every third frame arriving five frames late:
    /// the late frames are weighed at the ball retrodicted to their capture time, so
    /// they agree with the others instead of pulling the ball back.
    #[test]
    fn bounce_into_puts_particles_back_and_turns_them_at_half_speed() {
        let mut p = [-2.0, -1.0, 0.0, 1.0, 3.0, -0.0];
        let mut v = [1.0, -2.0, 0.5, 4.0, 2.0, 0.0];
        bounce_into(&mut p, &mut v, -1.0, 1.0);
        assert_eq!(p, [-1.0, -1.0, 0.0, 1.0, 1.0, -0.0]);
        // Outside: clamped, velocity × −0.5; on the bound or inside: untouched.
        assert_eq!(v, [-0.5, -2.0, 0.5, 4.0, -1.0, 0.0]);
        assert!(p[5].is_sign_negative() && v[5].is_sign_positive());
    }

    /// Particles placed on a Gaussian locus (an own ball percept) spread as its
    /// covariance says: σ along its axis and across it, the axis turned off the
    /// field's; not a round blur of the larger σ.
    #[test]
    fn particles_placed_on_a_gaussian_locus_have_its_covariance() {
        let map = four_legged_2005();
        let mut model = BallModel::new(BallModelParams::default(), map.carpet, 5);
        let (mean, along, across) = (Vec2::new(0.5, -0.3), 0.15, 0.04);
        let axis = Vec2::new(0.6, 0.8);
        let relation = Relation {
            locus: Locus::Gaussian(GaussianLocus {
                mean,
                axis,
                along,
                across,
            }),
            sigma: along,
        };
        let normal = Vec2::new(-axis.y, axis.x);
        let (mut sa, mut sc, mut sac) = (0.0, 0.0, 0.0);
        let n = model.xs.len();
        for i in 0..n {
            assert!(model.place_on_locus(i, &relation, None));
            let d = Vec2::new(model.xs[i], model.ys[i]) - mean;
            let (a, c) = (d.dot(&axis), d.dot(&normal));
            (sa, sc, sac) = (sa + a * a, sc + c * c, sac + a * c);
        }
        let (sd_a, sd_c) = ((sa / n as f64).sqrt(), (sc / n as f64).sqrt());
        assert!((sd_a / along - 1.0).abs() < 0.1, "σ along {sd_a}");
        assert!((sd_c / across - 1.0).abs() < 0.1, "σ across {sd_c}");
        assert!(
            (sac / n as f64).abs() < 0.1 * along * across,
            "correlation {sac}"
        );
    }

    #[test]
    fn late_frames_of_a_rolling_ball_are_weighed_at_their_capture_time() {
        let map = four_legged_2005();
        let a = BallModelParams::default().deceleration_mps2;
        let truth = |t: f64| {
            let (x, y, _, _) = roll(-1.5, -0.5, 1.2, 0.4, t, a);
            Vec2::new(x, y)
        };
        let point = |t: f64| Relation {
            locus: Locus::Point(truth(t)),
            sigma: 0.05,
        };
        let seed = std::env::var("LOCUS_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(3);
        let mut m = BallModel::new(BallModelParams::default(), map.carpet, seed);
        let mut held: Vec<u64> = Vec::new();
        let (mut late_applied, mut delivered) = (0, 0);
        for k in 0..45u64 {
            let capture = k * 33_333;
            if k % 3 == 2 {
                held.push(capture);
            } else {
                m.update(&[point(capture as f64 * 1e-6)], capture, capture);
            }
            // A held frame arrives five frames (0.17 s, 0.2 m of rolling) late.
            if let Some(&c) = held.first()
                && capture >= c + 5 * 33_333
            {
                held.remove(0);
                delivered += 1;
                let outcome = m.update(&[point(c as f64 * 1e-6)], c, capture);
                late_applied += usize::from(outcome == UpdateOutcome::Applied);
            }
        }
        assert!(delivered >= 10);
        assert_eq!(
            late_applied, delivered,
            "every late frame within the age limit is used"
        );
        let e = m.estimate();
        let t = e.observed_at_us.expect("observed") as f64 * 1e-6;
        let (_, _, vx, vy) = roll(-1.5, -0.5, 1.2, 0.4, t, a);
        let error = (e.position - truth(t)).norm();
        let v_error = (e.velocity - Vec2::new(vx, vy)).norm() / vx.hypot(vy);
        // Over seeds 1–8 (`LOCUS_SEED`): 1.4–3.2 mm and at most 2.7 % off; weighed at
        // their arrival instead, the late frames leave the ball 42–46 mm behind.
        assert!(error < 0.015, "position {error:.4} m off at {t:.2} s");
        assert!(
            v_error < 0.05,
            "velocity {:?} vs ({vx:.2}, {vy:.2})",
            e.velocity
        );
    }

    #[test]
    fn two_point_relations_pull_a_static_ball_in() {
        let map = four_legged_2005();
        let mut m = BallModel::new(BallModelParams::default(), map.carpet, 1);
        assert!(!m.estimate().available);
        let truth = Vec2::new(0.5, -0.3);
        let rel = [Relation {
            locus: Locus::Point(truth),
            sigma: 0.1,
        }];
        for k in 0..30 {
            m.update(&rel, k * 33_000, k);
        }
        let e = m.estimate();
        assert!(e.available);
        assert!((e.position - truth).norm() < 0.05, "{:?}", e.position);
        assert!(e.velocity.norm() < 0.2, "{:?}", e.velocity);
        // A frame older than the age limit is not used.
        assert_eq!(m.update(&rel, 0, 99), UpdateOutcome::TooOld);
        assert_eq!(m.update(&[], 2_000_000, 99), UpdateOutcome::NothingToApply);
    }

    /// KLD-sampling: a ball pinned by a point relation runs with `min_particles`; when
    /// a flag circle elsewhere takes over (the ball kicked, and only the circle says
    /// where: spread along it, dozens of cells) the count grows back to most of them, and shrinks again once a point pins it; off, the
    /// count never changes.
    #[test]
    fn kld_sampling_adapts_the_ball_particles_to_the_belief() {
        let map = four_legged_2005();
        let count = |m: &BallModel| m.sample(usize::MAX).len();
        let off = BallModelParams {
            kld_epsilon: 0.0,
            ..BallModelParams::default()
        };
        let point = |p: Vec2| Relation {
            locus: Locus::Point(p),
            sigma: 0.05,
        };
        let circle = Relation {
            locus: Locus::Circle {
                centre: Vec2::new(-1.5, 0.5),
                radius: 0.8,
                growth: crate::ball::relations::SigmaGrowth::constant(0.05),
                viewpoint: None,
            },
            sigma: 0.05,
        };
        let at = Vec2::new(0.6, -0.8);
        for (params, adapts) in [(BallModelParams::default(), true), (off, false)] {
            assert!(params.kld_epsilon > 0.0 || !adapts);
            let mut m = BallModel::new(params, map.carpet, 4);
            assert_eq!(count(&m), params.particles);
            let mut t = 0;
            let mut counts = Vec::new();
            for (rel, frames) in [(point(at), 20), (circle.clone(), 20), (point(at), 20)] {
                for _ in 0..frames {
                    t += 33_000;
                    m.update(std::slice::from_ref(&rel), t, t);
                    counts.push(count(&m));
                }
            }
            assert!((m.estimate().position - at).norm() < 0.05);
            if adapts {
                let most = |r: std::ops::Range<usize>| counts[r].iter().copied().max();
                assert_eq!(counts[19], params.min_particles, "{counts:?}");
                assert!(most(20..40) > Some(params.particles * 3 / 5), "{counts:?}");
                assert_eq!(counts[59], params.min_particles, "{counts:?}");
            } else {
                assert!(counts.iter().all(|&c| c == params.particles));
            }
        }
        // A filter smaller than `min_particles` keeps all of its own (configs written
        // before KLD-sampling was the default still load); none at all is a mistake.
        let few = BallModelParams {
            particles: 50,
            ..BallModelParams::default()
        };
        assert!(few.validate().is_ok());
        let mut m = BallModel::new(few, map.carpet, 4);
        for k in 1..=10 {
            m.update(&[point(at)], k * 33_000, k * 33_000);
        }
        assert_eq!(count(&m), 50);
        let none = BallModelParams {
            min_particles: 0,
            ..BallModelParams::default()
        };
        assert!(none.validate().is_err());
    }
}
