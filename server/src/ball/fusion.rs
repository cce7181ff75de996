//! How a field's shared ball is fused from one robot's frame: which relations a frame
//! gives (with the policy for the robot's own ball percept), and the method the field
//! was created with — percept relations into the particle ball model, or the paper's
//! belief-merge baseline over every robot's egocentric ball.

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
    let (sigma_xy, sigma_theta) = pose_sigmas(&pose.covariance);
    // A pose that leaned on the modeled ball would feed the ball model its own
    // output, unless this image's two landmarks pin the pose by themselves.
    let landmarks = frame.flags.len()
        + frame
            .goals
            .iter()
            .filter(|g| g.left_post_bearing.is_some() && g.right_post_bearing.is_some())
            .count();
    if (landmarks >= 2 || !own_ball.leaned_on_ball)
        && !own_ball.recovering
        && pose.quality >= Quality::Ok
        && sigma_xy <= p.own_ball_max_sigma_xy
        && sigma_theta <= p.own_ball_max_sigma_theta
        && pose.covariance.iter().all(|c| c.is_finite())
    {
        out.push(own_ball_relation(&pose.pose, &pose.covariance, ball, sm));
    }
    out
}

/// The field's ball belief: the percept-relation filter or the merged baseline.
enum Belief {
    Relations(Box<BallModel>),
    Merged(Vec<(Vec2, f64)>),
}

/// The field's shared ball: its belief and the estimate after the last frame.
pub(crate) struct SharedBall {
    belief: Belief,
    estimate: BallEstimate,
    params: BallModelParams,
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
