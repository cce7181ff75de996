//! Self-localizers: one per robot, chosen at registration.

pub mod border_kalman;
pub mod dead_reckoning;
pub mod mcl;

use crate::estimate::{BallEstimate, PoseEstimate};
use crate::field_map::FieldMap;
use crate::geometry::Pose2;
use crate::percepts::Frame;
use crate::sensor_model::SensorModel;

/// Which self-localization method a robot uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LocalizerKind {
    /// Monte-Carlo localization from flags, goals and the modeled ball.
    Mcl,
    /// Kalman filter (EKF) on border lines.
    BorderKalman,
    /// Border lines with the paper's fixed gains.
    BorderFixedGain,
}

/// A pose with its standard deviations, to start or reset a localizer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseWithSigma {
    pub pose: Pose2,
    pub sigma_xy: f64,
    pub sigma_theta: f64,
}

/// What a localizer may use besides the frame itself.
pub struct FrameContext<'a> {
    pub map: &'a FieldMap,
    pub sensor_model: &'a SensorModel,
    /// The field's shared ball belief before this frame.
    pub ball: &'a BallEstimate,
}

/// A robot's self-localization filter.
pub trait SelfLocalizer: Send {
    /// Applies one validated frame: motion first, then the percepts.
    fn apply(&mut self, frame: &Frame, ctx: &FrameContext<'_>);
    /// The current belief in summary form.
    fn estimate(&self) -> PoseEstimate;
    /// Sets a pose, or (with `None`) goes back to global uncertainty.
    fn reset(&mut self, pose: Option<PoseWithSigma>);
    /// Whether the filter is recovering from being lost (it reset recently): its pose
    /// may be confidently wrong, so it must not feed the shared ball model.
    fn recovering(&self) -> bool {
        false
    }
    /// Whether its pose leans on the field's modeled ball: the ball was good enough to
    /// localize against in the last frame (used unless the filter is `recovering`).
    fn leans_on_modeled_ball(&self) -> bool {
        false
    }
    /// Up to `n` weighted particles, for clients that draw the belief.
    fn sample_particles(&self, _n: usize) -> Vec<(Pose2, f64)> {
        Vec::new()
    }
}
