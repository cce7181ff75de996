//! How a field's shared ball is fused from one robot's frame: which relations a frame
//! gives (with the policy for the robot's own ball percept), and the method the field
//! was created with — percept relations into the particle ball model, or the paper's
//! belief-merge baseline over every robot's egocentric ball.

use crate::ball::batch_fix::{BallPath, BatchFixParams, FixProblem};
use crate::ball::fix_window::{FixWindow, PosePrior};
use crate::ball::merge::merged_estimate;
use crate::ball::model::{BallModel, BallModelParams, FrameRelations, UpdateOutcome};
use crate::ball::relations::{Relation, flag_ball_relation, goal_ball_relation, own_ball_relation};
use crate::estimate::{BallEstimate, PoseEstimate, Quality, pose_sigmas};
use crate::frame::Frame;
use crate::particles::summary::strided;
use locus_field::geometry::{Rect, Vec2};
use locus_field::map::FieldMap;
use locus_field::sensor_model::SensorModel;
use serde::{Deserialize, Serialize};
use tracing::debug;

/// How the shared ball model combines what the robots see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BallFusionMode {
    /// Sensor fusion of ball–landmark relations from every robot (the paper's method).
    #[default]
    PerceptRelations,
    /// The paper's baseline: merge the robots' field-frame ball beliefs.
    BeliefMerge,
}

/// What decides whether a robot's own ball percept may become a relation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct OwnBall {
    /// The localizer reset recently: its pose may be confidently wrong.
    pub recovering: bool,
    /// The pose of this frame used the modeled ball.
    pub leaned_on_ball: bool,
}

/// The percept relations of one frame; with a confident pose (not recovering from
/// being lost) the robot's own ball percept is one more — when this image holds two
/// landmarks, or the pose did not lean on the modeled ball.
pub(crate) fn frame_relations(
    map: &FieldMap,
    sm: &SensorModel,
    p: &BallModelParams,
    frame: &Frame,
    pose: &PoseEstimate,
    own_ball: OwnBall,
) -> Vec<Relation> {
    let Some(ball) = &frame.ball else {
        return Vec::new();
    };
    let mut out: Vec<Relation> = frame
        .flags
        .iter()
        .map(|f| flag_ball_relation(map, f, ball, sm))
        .collect();
    out.extend(
        frame
            .goals
            .iter()
            .filter_map(|g| goal_ball_relation(map, g, ball, sm)),
    );
    if own_pose_trusted(p, frame, pose, own_ball) {
        out.push(own_ball_relation(&pose.pose, &pose.covariance, ball, sm));
    }
    out
}

/// Whether the robot's pose after `frame` may say where its ball is (and, for the
/// batch fix, be a prior of its pose): confident, not recovering, and not leaning on
/// the modeled ball unless this image's two landmarks pin the pose by themselves — a
/// pose that leaned on the modeled ball would feed the ball its own output.
pub(crate) fn own_pose_trusted(
    p: &BallModelParams,
    frame: &Frame,
    pose: &PoseEstimate,
    own_ball: OwnBall,
) -> bool {
    let (sigma_xy, sigma_theta) = pose_sigmas(&pose.covariance);
    let landmarks = frame.flags.len()
        + frame
            .goals
            .iter()
            .filter(|g| g.left_post_bearing.is_some() && g.right_post_bearing.is_some())
            .count();
    (landmarks >= 2 || !own_ball.leaned_on_ball)
        && !own_ball.recovering
        && pose.quality >= Quality::Ok
        && sigma_xy <= p.own_ball_max_sigma_xy
        && sigma_theta <= p.own_ball_max_sigma_theta
        && pose.covariance.iter().all(|c| c.is_finite())
}

/// The field's ball belief: the percept-relation filter or the merged baseline.
enum Belief {
    Relations(Box<BallModel>),
    Merged(Vec<(Vec2, f64)>),
}

/// The last batch fix of the dominant mode: when (capture time), where the filter's
/// mode was, and what the fix made of it.
#[derive(Debug, Clone, Copy)]
struct LastFix {
    time_us: u64,
    filter_position: Vec2,
    /// The ball's path from the fix on: a rolling ball is carried along it.
    path: BallPath,
    covariance: nalgebra::Matrix2<f64>,
}

/// Why a batch fix was not used (logged).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Unused {
    FitsBadly,
    FarFromItsMode,
    OffTheCarpet,
    TooWide,
}

/// The field's shared ball: its belief and the estimate after the last frame.
pub(crate) struct SharedBall {
    belief: Belief,
    estimate: BallEstimate,
    params: BallModelParams,
    /// The robots' recent images, for the batch fix.
    window: FixWindow,
    last_fix: Option<LastFix>,
    /// The last attempt's dominant fix when it was too wide to use: the images pin
    /// the ball less than the filter's mode claims, so the mode is reported at
    /// least this wide until the next attempt.
    wide_floor: Option<nalgebra::Matrix2<f64>>,
    /// The covariance the widening last wrote: a pass that left the estimate as it
    /// was (no frame with ball relations) must not widen it again.
    widened: Option<nalgebra::Matrix2<f64>>,
    /// When (ball clock) the fix was last tried.
    last_attempt_us: Option<u64>,
    /// Since when (capture time) the filter's ball has been slow enough to fix: the
    /// fix takes no image from before (a kick, a fast roll).
    slow_since_us: Option<u64>,
}

impl SharedBall {
    pub fn new(mode: BallFusionMode, params: BallModelParams, carpet: Rect, seed: u64) -> Self {
        let belief = match mode {
            BallFusionMode::PerceptRelations => {
                Belief::Relations(Box::new(BallModel::new(params, carpet, seed)))
            }
            BallFusionMode::BeliefMerge => Belief::Merged(Vec::new()),
        };
        Self {
            belief,
            estimate: BallEstimate::unavailable(),
            params,
            window: FixWindow::default(),
            last_fix: None,
            wide_floor: None,
            widened: None,
            last_attempt_us: None,
            slow_since_us: None,
        }
    }

    /// Keeps robot `robot_id`'s accepted frame for the batch fix (PERCEPT_RELATIONS
    /// with the fix on), with `prior_before`: its localizer's pose before this
    /// frame's percepts, when that may be trusted.
    pub fn observe_image(
        &mut self,
        robot_id: &str,
        frame: &Frame,
        prior_before: Option<PosePrior>,
        fix: &BatchFixParams,
    ) {
        if fix.enabled && matches!(self.belief, Belief::Relations(_)) {
            self.window.push(
                robot_id,
                frame,
                prior_before,
                fix.max_images_per_robot,
                fix.window_us(),
            );
        }
    }

    /// Forgets a robot's images (unregistered, or reset).
    pub fn forget_robot(&mut self, robot_id: &str) {
        self.window.forget(robot_id);
    }

    /// Refines the estimate's modes by the batch fix of the window's images, at most
    /// every `interval_s` (whatever came of the last attempt); in between, the last
    /// fix of the dominant mode stands, carried along its path, while the filter's
    /// mode stays near where it was fixed, and a dominant fix too wide to use widens
    /// the mode. Only a ball the filter has at most `max_speed_mps` fast is fixed,
    /// from the images since it became that slow.
    pub fn refine(&mut self, map: &FieldMap, sm: &SensorModel, fix: &BatchFixParams) {
        if !fix.enabled || !self.estimate.available {
            return;
        }
        let Some(now) = self.estimate.observed_at_us else {
            return;
        };
        if self.estimate.velocity.norm() > fix.max_speed_mps {
            self.slow_since_us = None;
            self.last_fix = None;
            self.wide_floor = None;
            return;
        }
        // A ball clock that went back (it restarted) starts everything anew.
        let slow_since = match self.slow_since_us {
            Some(t) if t <= now => t,
            _ => {
                self.last_fix = None;
                self.wide_floor = None;
                self.last_attempt_us = None;
                now
            }
        };
        self.slow_since_us = Some(slow_since);
        let near = |a: Vec2, b: Vec2, cov: &nalgebra::Matrix2<f64>| {
            let spread = 3.0 * cov.trace().max(0.0).sqrt();
            (a - b).norm() <= fix.max_shift_m + spread
        };
        // The ball's random walk over `span_us` (the filter's `position_noise`,
        // which the fix leaves out).
        let walk = |span_us: u64| {
            nalgebra::Matrix2::identity()
                * (self.params.position_noise.powi(2) * span_us as f64 * 1e-6 / 3.0)
        };
        let interval_us = (fix.interval_s * 1e6) as u64;
        if self
            .last_attempt_us
            .is_some_and(|t| t <= now && now - t < interval_us)
        {
            if let Some(last) = self.last_fix
                && near(
                    self.estimate.position,
                    last.filter_position,
                    &self.estimate.covariance,
                )
            {
                let since_us = now.saturating_sub(last.time_us);
                let covariance = last.covariance + walk(since_us);
                let position = last.path.at(since_us as f64 * 1e-6);
                self.estimate.position = position;
                self.estimate.covariance = covariance;
                if let Some(m) = self.estimate.modes.first_mut() {
                    m.position = position;
                    m.covariance = covariance;
                }
            }
            self.widen_dominant();
            return;
        }
        self.last_attempt_us = Some(now);
        self.wide_floor = None;
        let previous = self.last_fix.take();
        let from = now.saturating_sub(fix.window_us()).max(slow_since);
        let (ids, robots) = self.window.robots(from, now, fix.max_robots);
        if robots.is_empty() {
            return;
        }
        let problem = FixProblem::new(map, sm, *fix, &robots, now, self.params.deceleration_mps2);
        let dominant = self.estimate.position;
        let velocity = self.estimate.velocity;
        let mut refined_dominant = None;
        for (k, mode) in self.estimate.modes.iter_mut().enumerate().take(3) {
            // The dominant mode starts where the last fix carries the ball, when that
            // is still this mode: fewer iterations than from the filter's mode.
            let carried = previous.filter(|_| k == 0).map(|last| {
                let at = last.path.at(now.saturating_sub(last.time_us) as f64 * 1e-6);
                (at, last.covariance)
            });
            let start = carried
                .map(|(at, _)| at)
                .filter(|p| near(*p, mode.position, &mode.covariance));
            let Some(f) = problem.solve(start.unwrap_or(mode.position), velocity) else {
                debug!(mode = k, "ball fix did not converge");
                continue;
            };
            let per_dof = f.chi2 / f.dof.max(1) as f64;
            // A fix that fits badly, jumped to another mode, left the carpet, or is
            // wider than the shift it may make (the images leave the ball free along
            // a direction) is not used.
            // Data that disagree with the model widen the fix (the Birge ratio).
            let scaled = f.covariance * per_dof.max(1.0);
            let rejected = if per_dof > fix.max_chi2_per_dof {
                Some(Unused::FitsBadly)
            } else if !near(f.position, mode.position, &mode.covariance)
                // A fix that stays with the last one (the filter's mode lagging behind
                // what the images say) is the same ball's.
                && !carried.is_some_and(|(at, cov)| near(f.position, at, &cov))
            {
                Some(Unused::FarFromItsMode)
            } else if !map.carpet.contains(f.position) {
                Some(Unused::OffTheCarpet)
            } else if f.covariance.trace() > fix.max_shift_m.powi(2) {
                Some(Unused::TooWide)
            } else {
                None
            };
            if let Some(why) = rejected {
                debug!(
                    mode = k,
                    chi2_per_dof = per_dof,
                    shift_m = (f.position - mode.position).norm(),
                    "ball fix not used: {why:?}"
                );
                if k == 0 && why == Unused::TooWide {
                    // No direction wider than the carpet (one the images leave free).
                    let cap = map.carpet.width().powi(2) + map.carpet.height().powi(2);
                    let mut eigen = scaled.symmetric_eigen();
                    eigen.eigenvalues = eigen.eigenvalues.map(|v| v.clamp(0.0, cap));
                    let wide = eigen.recompose();
                    self.wide_floor = wide.iter().all(|v| v.is_finite()).then_some(wide);
                }
                continue;
            }
            // The ball's random walk over the window is the fix's floor.
            let covariance = scaled + walk(now - from);
            debug!(
                mode = k,
                chi2_per_dof = per_dof,
                shift_m = (f.position - mode.position).norm(),
                sigma_m = covariance.trace().sqrt(),
                robots = robots.len(),
                "ball fix used"
            );
            if k == 0 {
                self.window.set_starts(&ids, &f.poses);
                refined_dominant = Some(LastFix {
                    time_us: now,
                    filter_position: dominant,
                    path: f.path(),
                    covariance,
                });
            }
            mode.position = f.position;
            mode.covariance = covariance;
        }
        if let Some(last) = refined_dominant {
            self.estimate.position = last.path.at(0.0);
            self.estimate.covariance = last.covariance;
            self.last_fix = Some(last);
        }
        self.widen_dominant();
    }

    /// The dominant mode widened by the last too-wide fix (the sum is at least as
    /// wide as either in every direction), once per estimate the filter made.
    fn widen_dominant(&mut self) {
        let Some(wide) = self.wide_floor else {
            return;
        };
        if self.widened == Some(self.estimate.covariance) {
            return;
        }
        let covariance = self.estimate.covariance + wide;
        self.widened = Some(covariance);
        self.estimate.covariance = covariance;
        if let Some(m) = self.estimate.modes.first_mut() {
            m.covariance = covariance;
        }
    }

    pub fn mode(&self) -> BallFusionMode {
        match self.belief {
            Belief::Relations(_) => BallFusionMode::PerceptRelations,
            Belief::Merged(_) => BallFusionMode::BeliefMerge,
        }
    }

    pub fn estimate(&self) -> &BallEstimate {
        &self.estimate
    }

    /// PERCEPT_RELATIONS: the relations of frames that waited together, fused in one
    /// pass of the ball model (`BallModel::update_batch`).
    pub fn apply_relations_batch(&mut self, frames: &[(&[Relation], &Frame)]) {
        let Belief::Relations(model) = &mut self.belief else {
            return;
        };
        let batch: Vec<FrameRelations<'_>> = frames
            .iter()
            .map(|(relations, frame)| FrameRelations {
                relations,
                capture_us: frame.capture_time_us,
                receive_us: frame.receive_time_us,
            })
            .collect();
        match model.update_batch(&batch) {
            UpdateOutcome::Applied => self.estimate = model.estimate(),
            UpdateOutcome::TooOld => {
                debug!(frames = frames.len(), "ball relations too old, not used")
            }
            UpdateOutcome::NothingToApply => {}
        }
    }

    /// BELIEF_MERGE: the robots' field-frame ball clouds merged into one belief.
    pub fn apply_merged(&mut self, per_robot: &[Vec<(Vec2, f64)>], receive_time_us: u64) {
        let Belief::Merged(_) = &self.belief else {
            return;
        };
        let (estimate, points) = merged_estimate(
            per_robot,
            receive_time_us,
            self.params.mode_radius_m,
            self.params.mode_weight_threshold,
        );
        self.estimate = estimate;
        self.belief = Belief::Merged(points);
    }

    /// Restarts the belief around a saved estimate (a server restart): the particle
    /// model around its position and covariance, the merged belief at its position.
    pub fn restart_around(&mut self, estimate: BallEstimate) {
        if !estimate.available {
            return;
        }
        match &mut self.belief {
            Belief::Relations(model) => model.restart_around(&estimate),
            Belief::Merged(points) => *points = vec![(estimate.position, 1.0)],
        }
        self.estimate = estimate;
    }

    /// Up to `n` weighted particles of the belief.
    pub fn sample(&self, n: usize) -> Vec<(Vec2, f64)> {
        match &self.belief {
            Belief::Relations(model) => model.sample(n),
            Belief::Merged(points) => strided(points.len(), n).map(|i| points[i]).collect(),
        }
    }
}
