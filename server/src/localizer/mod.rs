//! Self-localizers: one per robot, chosen at registration.

pub mod border_kalman;
pub mod mcl;
pub mod motion;

use crate::estimate::{BallEstimate, PoseEstimate};
use crate::frame::Frame;
use locus_field::geometry::Pose2;
use locus_field::map::FieldMap;
use locus_field::sensor_model::SensorModel;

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

impl LocalizerKind {
    /// Border-line localizers see nothing on a field without walls.
    pub fn needs_walls(self) -> bool {
        matches!(
            self,
            LocalizerKind::BorderKalman | LocalizerKind::BorderFixedGain
        )
    }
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

/// The configuration sections of the localizers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LocalizerSettings {
    pub motion_noise: motion::MotionNoise,
    pub mcl: mcl::MclParams,
    pub border_kalman: border_kalman::BorderKalmanParams,
}

/// How a robot's localizer is set up at registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSetup {
    pub kind: LocalizerKind,
    pub initial: Option<PoseWithSigma>,
    /// MCL never uses the modeled ball (for with/without comparisons).
    pub ignore_modeled_ball: bool,
}

#[cfg(test)]
impl RobotSetup {
    pub fn new(kind: LocalizerKind, initial: Option<PoseWithSigma>) -> Self {
        Self {
            kind,
            initial,
            ignore_modeled_ball: false,
        }
    }
}

/// A new localizer for a robot on `map`, seeded with `seed`.
pub(crate) fn make_localizer(
    setup: RobotSetup,
    settings: &LocalizerSettings,
    map: &FieldMap,
    seed: u64,
) -> Box<dyn SelfLocalizer> {
    let RobotSetup {
        kind,
        initial,
        ignore_modeled_ball,
    } = setup;
    match kind {
        LocalizerKind::Mcl => Box::new(mcl::Mcl::new(
            mcl::MclParams {
                use_modeled_ball: settings.mcl.use_modeled_ball && !ignore_modeled_ball,
                ..settings.mcl
            },
            settings.motion_noise,
            map.carpet,
            seed,
            initial,
        )),
        LocalizerKind::BorderKalman | LocalizerKind::BorderFixedGain => {
            Box::new(border_kalman::BorderKalman::new(
                map,
                settings.border_kalman,
                if kind == LocalizerKind::BorderKalman {
                    border_kalman::BorderUpdate::Ekf
                } else {
                    border_kalman::BorderUpdate::FixedGain
                },
                settings.motion_noise,
                initial,
            ))
        }
    }
}
