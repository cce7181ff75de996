//! How a field's shared ball is fused from one robot's frame: which relations a frame
//! gives (with the policy for the robot's own ball percept), and the method the field
//! was created with — percept relations into the particle ball model, or the paper's
//! belief-merge baseline over every robot's egocentric ball.

use crate::ball::batch_fix::{BallFix, BallPath, BatchFixParams, FixProblem};
use crate::ball::fix_window::{FixWindow, PosePrior};
use crate::ball::merge::merged_estimate;
use crate::ball::model::{BallModel, BallModelParams, FrameRelations, UpdateOutcome};
use crate::ball::relations::{Relation, flag_ball_relation, goal_ball_relation, own_ball_relation};
use crate::estimate::{BallEstimate, BallMode, PoseEstimate, Quality, pose_sigmas};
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
    let landmarks = crate::frame::pose_landmarks(&frame.flags, &frame.goals);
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

/// What the last attempt at a batch fix reported: it stands until the next attempt
/// while the filter's dominant mode stays where it was then.
#[derive(Debug, Clone)]
struct LastAttempt {
    time_us: u64,
    /// The filter's modes then: while its dominant mode is near one of them, the
    /// attempt stands (mode weights along a curve the images leave free swap the
    /// dominant one from frame to frame).
    filter_positions: Vec<Vec2>,
    /// The reported dominant mode's fix, when it was one: the ball's path from then
    /// on (a rolling ball is carried along it) and its covariance.
    fix: Option<(BallPath, nalgebra::Matrix2<f64>)>,
    /// The modes reported then, dominant first.
    modes: Vec<BallMode>,
}

impl LastAttempt {
    /// Its dominant fix's ball carried along its path to ball time `now`, with the
    /// fix's covariance (no random walk added).
    fn carried_to(&self, now: u64) -> Option<(Vec2, nalgebra::Matrix2<f64>)> {
        let since_s = now.saturating_sub(self.time_us) as f64 * 1e-6;
        self.fix.map(|(path, cov)| (path.at(since_s), cov))
    }
}

/// One mode of an attempt: a used fix, a too-wide one (reported at its filter mode,
/// widened), or a minimum the search found; weighted by its Laplace evidence.
struct Candidate<'a> {
    filter_mode: Option<usize>,
    /// Weighted by its evidence (a fix, a too-wide fix, a found minimum), not the
    /// filter's own mode.
    weighed: bool,
    mode: BallMode,
    log_evidence: f64,
    fix: Option<&'a BallFix>,
}

/// A filter mode's fix in one attempt: the mode's index, the fix, and its covariance
/// when used (None: too wide, reported at the mode widened).
type ModeFix = (usize, BallFix, Option<nalgebra::Matrix2<f64>>);

/// Most minima of a search (the best by χ²) that later attempts solve from again.
const MAX_SEARCHED: usize = 8;

/// A searched minimum replaces a mode's fix beside it when its χ² is lower by this
/// (χ²₂'s 63 % quantile: the poses and ball of the mode's fix did not reach it).
const SEARCH_BETTER_CHI2: f64 = 2.0;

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
    last_attempt: Option<LastAttempt>,
    /// The last attempt's dominant fix when it was too wide to use: the images pin
    /// the ball less than the filter's mode claims, so the mode is reported at
    /// least this wide until the next attempt.
    wide_floor: Option<nalgebra::Matrix2<f64>>,
    /// The covariance the widening last wrote: a pass that left the estimate as it
    /// was (no frame with ball relations) must not widen it again.
    widened: Option<nalgebra::Matrix2<f64>>,
    /// When (ball clock) the fix was last tried.
    last_attempt_us: Option<u64>,
    /// Attempts in a row whose dominant fix agreed with the last one (a full
    /// window, within 1σ): the interval to the next one grows with it.
    calm_attempts: u32,
    /// Since when (capture time) the filter's ball has been slow enough to fix: the
    /// fix takes no image from before (a kick, a fast roll).
    slow_since_us: Option<u64>,
    /// When (ball clock) the fix last searched the carpet, and the minima it found:
    /// each attempt until the next search starts from them too.
    last_search_us: Option<u64>,
    searched: Vec<Vec2>,
    /// The filter made a new estimate since `refine` last ran: what `refine` refines
    /// (without it the estimate is `refine`'s own output, not the filter's modes).
    filter_updated: bool,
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
            last_attempt: None,
            wide_floor: None,
            widened: None,
            last_attempt_us: None,
            calm_attempts: 0,
            slow_since_us: None,
            last_search_us: None,
            searched: Vec::new(),
            filter_updated: false,
        }
    }

    /// Whether frames' images are kept for the batch fix (PERCEPT_RELATIONS with
    /// the fix on): what a frame must hand `observe_image` is worth computing.
    pub fn keeps_images(&self, fix: &BatchFixParams) -> bool {
        fix.enabled && matches!(self.belief, Belief::Relations(_))
    }

    /// Keeps robot `robot_id`'s accepted frame for the batch fix (PERCEPT_RELATIONS
    /// with the fix on), with `prior_before`: its localizer's pose before this
    /// frame's percepts, when that may be trusted (`lost`: its localizer lost its
    /// pose; earlier priors are dropped).
    pub fn observe_image(
        &mut self,
        robot_id: &str,
        frame: &Frame,
        prior_before: Option<PosePrior>,
        lost: bool,
        fix: &BatchFixParams,
    ) {
        if self.keeps_images(fix) {
            self.window.push(
                robot_id,
                frame,
                prior_before,
                lost,
                fix.max_images_per_robot,
                fix.window_us(),
            );
        }
    }

    /// Forgets a robot's images (unregistered, or reset).
    pub fn forget_robot(&mut self, robot_id: &str) {
        self.window.forget(robot_id);
    }

    /// Refines the filter's new estimate by the batch fix of the window's images, at
    /// most every `interval_s` (whatever came of the last attempt; up to
    /// `max_interval_s` while the attempts agree, `calm_attempts`) while the filter's
    /// dominant mode stays near one of the modes the filter had then: in between, the
    /// attempt's modes stand (its dominant fix carried along its path). A dominant
    /// mode the last attempt never saw is fixed on the next ball time; at the same
    /// ball time a dominant fix too wide to use widens the filter's mode. A ball that
    /// rolls faster than `max_speed_mps` (the filter's fast dominant mode where the
    /// ball was reported) is not fixed; it is fixed from the images since it became
    /// that slow.
    pub fn refine(&mut self, map: &FieldMap, sm: &SensorModel, fix: &BatchFixParams) {
        if !std::mem::take(&mut self.filter_updated) || !fix.enabled || !self.estimate.available {
            return;
        }
        let Some(now) = self.estimate.observed_at_us else {
            return;
        };
        let near = |a: Vec2, b: Vec2, cov: &nalgebra::Matrix2<f64>| {
            let spread = 3.0 * cov.trace().max(0.0).sqrt();
            (a - b).norm() <= fix.max_shift_m + spread
        };
        // A fast dominant mode is the ball rolling when it is where the ball was last
        // reported (or nothing was): a rival cluster far from it that moves (particles
        // just placed with their random velocities) is not, and the attempt below
        // weighs it against the others as a still ball. (Also taking the filter's
        // dominant mode at the last attempt as the ball cost Experiment B with camera
        // noise: one or two modes in 96 of 100 seeds, below its test's 97.)
        let ball_rolls = self
            .last_attempt
            .as_ref()
            .and_then(|last| last.modes.first())
            .is_none_or(|m| {
                near(
                    self.estimate.position,
                    m.position,
                    &(m.covariance + self.estimate.covariance),
                )
            });
        let fast = self.estimate.velocity.norm() > fix.max_speed_mps;
        if fast && ball_rolls {
            if self.slow_since_us.is_some() {
                debug!(
                    speed_mps = self.estimate.velocity.norm(),
                    ball_time_us = now,
                    "ball fix: the ball rolls too fast, no fix until it is slow"
                );
            }
            self.slow_since_us = None;
            self.last_attempt = None;
            self.calm_attempts = 0;
            self.wide_floor = None;
            self.searched.clear();
            return;
        }
        // A ball clock that went back (it restarted) starts everything anew.
        let slow_since = match self.slow_since_us {
            Some(t) if t <= now => t,
            _ => {
                self.last_attempt = None;
                self.calm_attempts = 0;
                self.wide_floor = None;
                self.last_attempt_us = None;
                self.last_search_us = None;
                self.searched.clear();
                now
            }
        };
        self.slow_since_us = Some(slow_since);
        // The ball's random walk over `span_us` (the filter's `position_noise`,
        // which the fix leaves out).
        let walk = |span_us: u64| {
            nalgebra::Matrix2::identity()
                * (self.params.position_noise.powi(2) * span_us as f64 * 1e-6 / 3.0)
        };
        let interval_us = fix.interval_us(self.calm_attempts);
        // The last attempt's modes stand while the filter's dominant mode is one the
        // attempt saw; a dominant mode it never saw (the filter moved to another
        // cluster) is fixed at once, on the next ball time, not left unrefined with
        // a particle cluster's covariance until the interval is over.
        let stands = self.last_attempt.as_ref().is_some_and(|last| {
            !last.modes.is_empty()
                && last
                    .filter_positions
                    .iter()
                    .any(|p| near(self.estimate.position, *p, &self.estimate.covariance))
        });
        if self
            .last_attempt_us
            .is_some_and(|t| t <= now && now - t < interval_us && (stands || t == now))
        {
            if stands && let Some(last) = &self.last_attempt {
                let mut modes = last.modes.clone();
                if let Some((at, covariance)) = last.carried_to(now) {
                    modes[0].position = at;
                    modes[0].covariance = covariance + walk(now.saturating_sub(last.time_us));
                }
                self.estimate.position = modes[0].position;
                self.estimate.covariance = modes[0].covariance;
                self.estimate.modes = modes;
            } else {
                self.widen_dominant();
            }
            return;
        }
        self.last_attempt_us = Some(now);
        self.wide_floor = None;
        let previous = self.last_attempt.take();
        // Not calm unless this attempt shows it (below).
        let calm_before = std::mem::take(&mut self.calm_attempts);
        let from = now.saturating_sub(fix.window_us()).max(slow_since);
        let (ids, robots) = self.window.robots(from, now, fix.max_robots);
        if robots.is_empty() {
            return;
        }
        let problem = FixProblem::new(map, sm, *fix, &robots, now, self.params.deceleration_mps2);
        // A fast rival's velocity is not the ball's.
        let velocity = if fast {
            Vec2::zeros()
        } else {
            self.estimate.velocity
        };
        let radius = self.params.mode_radius_m;
        // The filter's first modes' fixes: (mode, fix, its covariance if used).
        let mut fixes: Vec<ModeFix> = Vec::new();
        for (k, mode) in self.estimate.modes.iter().enumerate().take(3) {
            // The dominant mode starts where the last fix carries the ball, when that
            // is still this mode: fewer iterations than from the filter's mode.
            let carried = previous
                .as_ref()
                .filter(|_| k == 0)
                .and_then(|last| last.carried_to(now));
            let start = carried
                .map(|(at, _)| at)
                .filter(|p| near(*p, mode.position, &mode.covariance));
            let Some(f) = problem.solve(start.unwrap_or(mode.position), velocity) else {
                debug!(mode = k, "ball fix did not converge");
                continue;
            };
            if fixes
                .iter()
                .any(|(_, g, _)| (g.position - f.position).norm() <= radius)
            {
                // Another mode's start ran to the same minimum: one mode of it.
                debug!(mode = k, "ball fix joins another mode's");
                continue;
            }
            // A fix that stays with the last one (the filter's mode lagging behind
            // what the images say) is the same ball's.
            let with_its_mode = near(f.position, mode.position, &mode.covariance)
                || carried.is_some_and(|(at, cov)| near(f.position, at, &cov))
                || f.path()
                    .kicked_from()
                    .is_some_and(|p| near(p, mode.position, &mode.covariance));
            let per_dof = f.chi2 / f.dof.max(1) as f64;
            let shift_m = (f.position - mode.position).norm();
            match judge(&f, with_its_mode, map, fix, walk(now - from)) {
                Ok(covariance) => {
                    debug!(
                        mode = k,
                        chi2_per_dof = per_dof,
                        shift_m,
                        sigma_m = covariance.trace().sqrt(),
                        robots = robots.len(),
                        kicked = f.path().kicked_from().is_some(),
                        ball_time_us = now,
                        "ball fix used"
                    );
                    fixes.push((k, f, Some(covariance)));
                }
                Err(why) => {
                    debug!(
                        mode = k,
                        chi2_per_dof = per_dof,
                        shift_m,
                        ball_time_us = now,
                        "ball fix not used: {why:?}"
                    );
                    if why == Unused::TooWide {
                        fixes.push((k, f, None));
                    }
                }
            }
        }
        // Minima the filter lacks: found by the last search, solved again on this
        // window (their evidence is only comparable within one problem).
        let search_us = (fix.search_interval_s * 1e6) as u64;
        let none_pinned = problem.none_pinned();
        if fix.search_interval_s > 0.0
            && none_pinned
            && self
                .last_search_us
                .is_none_or(|t| now >= t.saturating_add(search_us))
        {
            self.last_search_us = Some(now);
            self.searched = problem
                .search(&map.carpet, radius)
                .into_iter()
                .take(MAX_SEARCHED)
                .map(|f| f.position)
                .collect();
            debug!(minima = self.searched.len(), "ball fix searched the carpet");
        }
        if !none_pinned {
            self.searched.clear();
        }
        let modes = &self.estimate.modes;
        // A filter mode with a used fix is reported at its fix: a minimum beside the
        // mode but away from its fix (the mode's start ran to another crossing) is
        // another mode of the images, not the filter mode again. One with a too-wide
        // fix is reported at its own position, widened.
        let has_fix = |fixes: &[ModeFix], k: usize| fixes.iter().any(|(j, _, _)| *j == k);
        let at_its_fix =
            |fixes: &[ModeFix], k: usize| fixes.iter().any(|(j, _, c)| *j == k && c.is_some());
        let mut found: Vec<(BallFix, nalgebra::Matrix2<f64>)> = Vec::new();
        for start in &self.searched {
            if found
                .iter()
                .any(|(f, _)| (f.position - *start).norm() <= radius)
            {
                continue;
            }
            let Some(f) = problem.solve(*start, Vec2::zeros()) else {
                continue;
            };
            let Ok(covariance) = judge(&f, true, map, fix, walk(now - from)) else {
                continue;
            };
            let per_dof = f.chi2 / f.dof.max(1) as f64;
            let sigma_m = covariance.trace().sqrt();
            if let Some(i) = fixes
                .iter()
                .position(|(_, g, _)| (g.position - f.position).norm() <= radius)
            {
                // Near a mode's fix: it replaces that fix when it fits clearly
                // better (the mode's start ran into a poorer minimum beside it).
                if f.chi2 + SEARCH_BETTER_CHI2 < fixes[i].1.chi2 {
                    debug!(
                        chi2_per_dof = per_dof,
                        sigma_m, "ball fix: a searched minimum fits its mode better"
                    );
                    fixes[i] = (fixes[i].0, f, Some(covariance));
                }
            } else if let Some(k) = (0..modes.len().min(3))
                .find(|&k| (modes[k].position - f.position).norm() <= radius && !has_fix(&fixes, k))
            {
                debug!(
                    mode = k,
                    chi2_per_dof = per_dof,
                    sigma_m,
                    "ball fix: a searched minimum fixes its mode"
                );
                fixes.push((k, f, Some(covariance)));
            } else if (0..modes.len())
                .all(|k| (modes[k].position - f.position).norm() > radius || at_its_fix(&fixes, k))
                && found
                    .iter()
                    .all(|(g, _)| (g.position - f.position).norm() > radius)
            {
                debug!(
                    chi2_per_dof = per_dof,
                    sigma_m, "ball fix found a mode the filter lacks"
                );
                found.push((f, covariance));
            }
        }
        let mut candidates: Vec<Candidate> = Vec::new();
        for (k, f, covariance) in &fixes {
            let mode = &modes[*k];
            candidates.push(match covariance {
                Some(c) => Candidate {
                    weighed: true,
                    filter_mode: Some(*k),
                    mode: BallMode {
                        position: f.position,
                        covariance: *c,
                        weight: 0.0,
                    },
                    log_evidence: f.log_evidence,
                    fix: Some(f),
                },
                // Too wide: at the filter's mode, widened by the fix; its evidence
                // with no direction wider than the carpet.
                None => {
                    let wide = wide_floor(f, map).unwrap_or_else(nalgebra::Matrix2::zeros);
                    Candidate {
                        weighed: true,
                        filter_mode: Some(*k),
                        mode: BallMode {
                            position: mode.position,
                            covariance: mode.covariance + wide,
                            weight: 0.0,
                        },
                        log_evidence: capped_evidence(f, map),
                        fix: None,
                    }
                }
            });
        }
        for (f, covariance) in &found {
            candidates.push(Candidate {
                weighed: true,
                filter_mode: None,
                mode: BallMode {
                    position: f.position,
                    covariance: *covariance,
                    weight: 0.0,
                },
                log_evidence: f.log_evidence,
                fix: Some(f),
            });
        }
        // The candidates take their filter modes' share of the belief between them,
        // each in proportion to its evidence; the filter's other modes keep theirs.
        let share: f64 = candidates
            .iter()
            .filter_map(|c| c.filter_mode.map(|k| modes[k].weight))
            .sum();
        let best = candidates
            .iter()
            .map(|c| c.log_evidence)
            .fold(f64::NEG_INFINITY, f64::max);
        let total: f64 = candidates
            .iter()
            .map(|c| (c.log_evidence - best).exp())
            .sum();
        for c in &mut candidates {
            c.mode.weight = if best.is_finite() {
                share * (c.log_evidence - best).exp() / total.max(1e-300)
            } else {
                // No evidence to weigh by (a singular Hessian): the filter's weights.
                c.filter_mode.map_or(0.0, |k| modes[k].weight)
            };
        }
        for (k, mode) in modes.iter().enumerate() {
            if !candidates.iter().any(|c| c.filter_mode == Some(k)) {
                candidates.push(Candidate {
                    filter_mode: Some(k),
                    weighed: false,
                    mode: *mode,
                    log_evidence: f64::NEG_INFINITY,
                    fix: None,
                });
            }
        }
        // Minima the images support are reported down to `min_mode_weight`; the
        // filter's own modes at its threshold.
        candidates.retain(|c| {
            c.mode.weight
                >= if c.weighed {
                    fix.min_mode_weight
                } else {
                    self.params.mode_weight_threshold
                }
        });
        candidates.sort_by(|a, b| b.mode.weight.total_cmp(&a.mode.weight));
        let Some(first) = candidates.first() else {
            return;
        };
        // Calm: a full window, and the dominant fix within its 1σ of the last
        // attempt's carried on, with as many modes as then.
        let calm = first.fix.zip(previous.as_ref()).is_some_and(|(f, last)| {
            now.saturating_sub(slow_since) >= fix.window_us()
                && last.modes.len() == candidates.len()
                && last
                    .carried_to(now)
                    .zip(first.mode.covariance.try_inverse())
                    .is_some_and(|((at, _), inv)| {
                        let d = f.position - at;
                        (d.transpose() * inv * d)[(0, 0)] <= 1.0
                    })
        });
        if calm {
            self.calm_attempts = calm_before.saturating_add(1);
        }
        if let Some(f) = first.fix {
            self.window.set_starts(&ids, &f.poses);
        } else if first.filter_mode == Some(0) && first.weighed {
            // The filter's dominant mode, too wide: widened until the next attempt.
            self.wide_floor = fixes
                .iter()
                .find(|(k, _, c)| *k == 0 && c.is_none())
                .and_then(|(_, f, _)| wide_floor(f, map));
        }
        let attempt = LastAttempt {
            time_us: now,
            filter_positions: modes.iter().map(|m| m.position).collect(),
            fix: first.fix.map(|f| (f.path(), first.mode.covariance)),
            modes: candidates.iter().map(|c| c.mode).collect(),
        };
        self.estimate.position = first.mode.position;
        self.estimate.covariance = first.mode.covariance;
        self.estimate.modes = attempt.modes.clone();
        // The widening is in the modes already.
        self.widened = Some(self.estimate.covariance);
        self.last_attempt = Some(attempt);
    }
}

/// Whether fix `f` may be used (`with_its_mode`: it stayed with the mode it started
/// from), with its covariance (Birge-scaled, floored by the ball's random walk `walk`
/// over the window); why not otherwise.
fn judge(
    f: &BallFix,
    with_its_mode: bool,
    map: &FieldMap,
    fix: &BatchFixParams,
    walk: nalgebra::Matrix2<f64>,
) -> Result<nalgebra::Matrix2<f64>, Unused> {
    let per_dof = f.chi2 / f.dof.max(1) as f64;
    // Data that disagree with the model widen the fix (the Birge ratio).
    let scaled = f.covariance * per_dof.max(1.0);
    if per_dof > fix.max_chi2_per_dof {
        Err(Unused::FitsBadly)
    } else if !with_its_mode {
        Err(Unused::FarFromItsMode)
    } else if !map.carpet.contains(f.position) {
        Err(Unused::OffTheCarpet)
    } else if f.covariance.trace() > fix.max_shift_m.powi(2) {
        Err(Unused::TooWide)
    } else {
        Ok(scaled + walk)
    }
}

/// A too-wide fix's covariance (Birge-scaled) with no direction wider than the
/// carpet (one the images leave free): what its mode is widened by.
fn wide_floor(f: &BallFix, map: &FieldMap) -> Option<nalgebra::Matrix2<f64>> {
    let scaled = f.covariance * (f.chi2 / f.dof.max(1) as f64).max(1.0);
    let wide = carpet_capped(&scaled, map);
    wide.iter().all(|v| v.is_finite()).then_some(wide)
}

/// Fix `f`'s evidence with no direction of its covariance wider than the carpet (the
/// ball is on it): a minimum the images leave free along some direction gains no
/// more from that freedom than the carpet allows. Equal to `f.log_evidence` for a
/// fix narrower than the carpet.
fn capped_evidence(f: &BallFix, map: &FieldMap) -> f64 {
    let capped = carpet_capped(&f.covariance, map);
    f.log_evidence
        + 0.5
            * (capped.determinant().max(1e-300).ln() - f.covariance.determinant().max(1e-300).ln())
}

/// `cov` with no σ² beyond the carpet's diagonal squared.
fn carpet_capped(cov: &nalgebra::Matrix2<f64>, map: &FieldMap) -> nalgebra::Matrix2<f64> {
    let cap = map.carpet.width().powi(2) + map.carpet.height().powi(2);
    let mut eigen = cov.symmetric_eigen();
    eigen.eigenvalues = eigen.eigenvalues.map(|v| v.clamp(0.0, cap));
    eigen.recompose()
}

impl SharedBall {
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
            UpdateOutcome::Applied => {
                self.estimate = model.estimate();
                self.filter_updated = true;
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{BallPercept, FlagPercept};
    use locus_field::geometry::Pose2;
    use locus_field::presets::four_legged_2005;
    use locus_field::sensor_model::SensorModel;
    use nalgebra::{Matrix2, Matrix3};

    const FRAME_US: u64 = 33_333;

    /// A shared ball whose window holds `frames` exact images of two robots, each
    /// seeing `ball` and one beacon on x = −1.35 (known geometry: with their poses
    /// known, the fix is the ball; without, the ball or its mirror across x = −1.35).
    fn ball_with_images(ball: Vec2, frames: u64, localized: bool) -> (SharedBall, FieldMap) {
        let map = four_legged_2005();
        let mut shared = SharedBall::new(
            BallFusionMode::PerceptRelations,
            BallModelParams::default(),
            map.carpet,
            1,
        );
        let fix = BatchFixParams::default();
        for k in 0..frames {
            push_images(&mut shared, &map, ball, k * FRAME_US, localized, &fix);
        }
        (shared, map)
    }

    fn push_images(
        shared: &mut SharedBall,
        map: &FieldMap,
        ball: Vec2,
        t: u64,
        localized: bool,
        fix: &BatchFixParams,
    ) {
        push_images_facing(shared, map, ball, ball, t, localized, fix);
    }

    /// `push_images` with both robots facing `look_at` rather than the ball.
    fn push_images_facing(
        shared: &mut SharedBall,
        map: &FieldMap,
        ball: Vec2,
        look_at: Vec2,
        t: u64,
        localized: bool,
        fix: &BatchFixParams,
    ) {
        for (id, at, flag) in [
            ("a", Vec2::new(-0.2, -0.6), 1),
            ("b", Vec2::new(-0.3, 1.2), 3),
        ] {
            let d = look_at - at;
            let pose = Pose2::new(at.x, at.y, d.y.atan2(d.x));
            let (bearing, distance) = pose.observe(ball);
            let view = locus_field::observation::flag_view(&pose, &map.landmarks[flag])
                .expect("the robot sees its beacon");
            let frame = Frame {
                capture_time_us: t,
                ball: Some(BallPercept {
                    bearing,
                    distance,
                    width_derived: false,
                }),
                flags: vec![FlagPercept {
                    landmark: flag,
                    left_bearing: view.left_bearing,
                    right_bearing: view.right_bearing,
                    distance: view.distance,
                    width_derived: false,
                }],
                ..Default::default()
            };
            let prior: PosePrior = (
                pose,
                Matrix3::from_diagonal(&nalgebra::Vector3::new(0.01, 0.01, 0.003)),
            );
            shared.observe_image(id, &frame, localized.then_some(prior), false, fix);
        }
    }

    /// What the particle filter would report: `modes` (position, weight), the first
    /// dominant, moving at `velocity`.
    fn filter_says(shared: &mut SharedBall, t: u64, modes: &[(Vec2, f64)], velocity: Vec2) {
        let covariance = Matrix2::identity() * 0.02f64.powi(2);
        shared.estimate = BallEstimate {
            available: true,
            position: modes[0].0,
            velocity,
            covariance,
            modes: modes
                .iter()
                .map(|&(position, weight)| BallMode {
                    position,
                    covariance,
                    weight,
                })
                .collect(),
            entropy_bits: 1.0,
            last_update_us: t,
            observed_at_us: Some(t),
        };
        shared.filter_updated = true;
    }

    #[test]
    fn a_fast_rival_cluster_does_not_discard_the_fix_but_a_rolling_ball_does() {
        let ball = Vec2::new(-0.6, 0.3);
        let (mut shared, map) = ball_with_images(ball, 10, true);
        // A speed limit below the clusters' 1.4 m/s (the default, 10 m/s, is beyond
        // any kick).
        let fix = BatchFixParams {
            max_speed_mps: 1.0,
            ..BatchFixParams::default()
        };
        let sm = SensorModel::default();
        let t = 9 * FRAME_US;
        filter_says(
            &mut shared,
            t,
            &[(ball + Vec2::new(0.05, -0.04), 1.0)],
            Vec2::zeros(),
        );
        shared.refine(&map, &sm, &fix);
        assert!(
            (shared.estimate().position - ball).norm() < 0.01,
            "{:?}",
            shared.estimate()
        );

        // The next frame: the filter's heaviest cluster is now one 1.5 m away whose
        // particles move (just placed there); the ball's own cluster is second.
        let rival = Vec2::new(0.9, -1.0);
        let next = |shared: &mut SharedBall, k: u64, dominant: Vec2| {
            let t = k * FRAME_US;
            push_images(shared, &map, ball, t, true, &fix);
            filter_says(
                shared,
                t,
                &[(dominant, 0.55), (ball + Vec2::new(0.03, 0.0), 0.45)],
                Vec2::new(1.4, 0.0),
            );
            shared.refine(&map, &sm, &fix);
        };
        next(&mut shared, 10, rival);
        let e = shared.estimate();
        assert!((e.position - ball).norm() < 0.01, "{e:?}");
        assert!(
            e.modes
                .iter()
                .all(|m| (m.position - rival).norm() > 0.3 || m.weight < 0.5),
            "{e:?}"
        );

        // The ball's own cluster moving that fast is a kick: the fix waits for a
        // slower ball and the filter's estimate stands.
        let kicked = ball + Vec2::new(0.04, 0.0);
        next(&mut shared, 11, kicked);
        assert_eq!(shared.estimate().position, kicked);
        assert!(shared.last_attempt.is_none());
    }

    #[test]
    fn a_crossing_beside_a_fixed_mode_but_away_from_its_fix_is_reported() {
        // Robots that do not know where they stand: the loci cross at the ball and at
        // its mirror 0.44 m away. The filter's one mode lies between, nearer the ball:
        // its fix runs to the ball, and the search's other minimum, within a mode
        // radius of the filter's mode but not of its fix, is the mirror.
        let ball = Vec2::new(-1.13, 0.3);
        let mirror = Vec2::new(-1.57, 0.3);
        let (mut shared, map) = ball_with_images(ball, 10, false);
        // Crossings this near are wide along the line between them unless the
        // distances are precise: a camera ten times as sharp.
        let fix = BatchFixParams {
            distance_common_sigma: 0.01,
            ..BatchFixParams::default()
        };
        let mut sm = SensorModel::default();
        for p in [&mut sm.ball, &mut sm.flag] {
            p.distance_sigma_m *= 0.1;
        }
        let mode = Vec2::new(-1.30, 0.3);
        assert!((mode - mirror).norm() < shared.params.mode_radius_m);
        filter_says(&mut shared, 9 * FRAME_US, &[(mode, 1.0)], Vec2::zeros());
        shared.refine(&map, &sm, &fix);
        let e = shared.estimate();
        let weight_at = |p: Vec2| {
            e.modes
                .iter()
                .filter(|m| (m.position - p).norm() < 0.05)
                .map(|m| m.weight)
                .sum::<f64>()
        };
        assert!(weight_at(ball) > 0.2 && weight_at(mirror) > 0.2, "{e:?}");
    }

    #[test]
    fn fixes_come_less_often_while_they_agree_and_at_once_when_the_filter_moves() {
        let ball = Vec2::new(-0.6, 0.3);
        let map = four_legged_2005();
        let mut shared = SharedBall::new(
            BallFusionMode::PerceptRelations,
            BallModelParams::default(),
            map.carpet,
            1,
        );
        let (sm, fix) = (SensorModel::default(), BatchFixParams::default());
        // One frame of both robots; whether the fix was tried on it.
        let frame = |shared: &mut SharedBall, k: u64, at: Vec2| {
            let t = k * FRAME_US;
            push_images(shared, &map, at, t, true, &fix);
            filter_says(
                shared,
                t,
                &[(at + Vec2::new(0.02, 0.0), 1.0)],
                Vec2::zeros(),
            );
            shared.refine(&map, &sm, &fix);
            (shared.last_attempt_us == Some(t)).then_some(t)
        };
        // Two seconds of a still ball.
        let attempts: Vec<u64> = (0..60)
            .filter_map(|k| frame(&mut shared, k, ball))
            .collect();
        let gaps: Vec<(u64, u64)> = attempts.windows(2).map(|w| (w[0], w[1] - w[0])).collect();
        let (interval, most) = (fix.interval_us(0), fix.interval_us(u32::MAX));
        // Until the window is full (1 s), every interval...
        assert!(
            gaps.iter()
                .filter(|(t, _)| *t < fix.window_us())
                .all(|(_, g)| *g <= interval + FRAME_US),
            "{gaps:?}"
        );
        // ... then longer, up to max_interval_s.
        let late: Vec<u64> = gaps
            .iter()
            .filter(|(t, _)| *t >= fix.window_us())
            .map(|(_, g)| *g)
            .collect();
        assert!(late.iter().all(|g| *g <= most + FRAME_US), "{gaps:?}");
        assert!(late.iter().any(|g| *g + FRAME_US > most), "{gaps:?}");
        assert!((shared.estimate().position - ball).norm() < 0.01);
        assert!(shared.calm_attempts > 0);

        // The ball nudged 10 cm (the filter's mode near the last one: the attempt
        // stands until its interval is over). The next fix, of images of two places,
        // is not used: the one after it comes after interval_s.
        let nudged = ball + Vec2::new(0.1, 0.0);
        let after: Vec<u64> = (60..80)
            .filter_map(|k| frame(&mut shared, k, nudged))
            .collect();
        assert!(after.len() >= 2, "{after:?}");
        assert!(after[0] - 59 * FRAME_US <= most + FRAME_US, "{after:?}");
        assert!(after[1] - after[0] <= interval + FRAME_US, "{after:?}");

        // The ball put 0.8 m away (slowly: no kick): the filter's mode there is one
        // the last attempt never saw, fixed on the next frame, and calm no more.
        let moved = ball + Vec2::new(0.0, -0.8);
        assert!(frame(&mut shared, 80, moved).is_some(), "{attempts:?}");
        assert_eq!(shared.calm_attempts, 0);
    }

    #[test]
    fn a_ball_kicked_off_its_still_mode_is_reported_where_it_rolled_to() {
        let map = four_legged_2005();
        let sm = SensorModel::default();
        let params = BallModelParams::default();
        // Still at p0 for 20 frames, then kicked at 0.85 m/s; 16 frames (0.5 s) later
        // the filter still has it lying at p0. The robots stand facing p0.
        let p0 = Vec2::new(-0.6, 0.3);
        let u = Vec2::new(0.6, 0.6);
        let (kick, frames) = (20u64, 36u64);
        let at = |k: u64| {
            let r = (k.saturating_sub(kick) * FRAME_US) as f64 * 1e-6;
            p0 + u * r - u / u.norm() * (0.5 * params.deceleration_mps2 * r * r)
        };
        for kicks in [true, false] {
            let fix = BatchFixParams {
                kicks,
                ..BatchFixParams::default()
            };
            let mut shared =
                SharedBall::new(BallFusionMode::PerceptRelations, params, map.carpet, 1);
            // The frames after the kick at which the reported ball was within 3 cm.
            let mut followed = 0;
            for k in 0..frames {
                let t = k * FRAME_US;
                push_images_facing(&mut shared, &map, at(k), p0, t, true, &fix);
                filter_says(&mut shared, t, &[(p0, 1.0)], Vec2::zeros());
                shared.refine(&map, &sm, &fix);
                let error = (shared.estimate().position - at(k)).norm();
                followed += usize::from(k > kick && error < 0.03 && (at(k) - p0).norm() > 0.2);
            }
            if kicks {
                // Found 0.27 s after the kick, 0.3 m from the mode the fix started at
                // (beyond max_shift_m: used, as it was kicked from there), and carried
                // along its path until the next attempt.
                assert!(followed >= 3, "followed at {followed} frames");
            } else {
                assert_eq!(followed, 0);
            }
        }
    }
}
