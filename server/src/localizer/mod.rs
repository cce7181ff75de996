//! Self-localizers: one per robot, chosen at registration.

pub mod border_kalman;
pub mod mcl;
pub mod motion;

use crate::error::LocusError;
use crate::estimate::{BallEstimate, PoseEstimate};
use crate::frame::Frame;
use locus_field::geometry::Pose2;
use locus_field::map::FieldMap;
use locus_field::sensor_model::SensorModel;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::PI;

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

/// A Gaussian pose belief (x, y, θ), to start or reset a localizer: a registration's
/// σ, or a restored robot's full covariance (whose correlations a σ pair would lose).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseBelief {
    pub pose: Pose2,
    /// Covariance of x, y, θ: m², m·rad, rad².
    pub covariance: Matrix3<f64>,
}

/// The largest σ a start pose may have, m and rad.
const MAX_SIGMA_XY: f64 = 100.0;
const MAX_SIGMA_THETA: f64 = 2.0 * PI;

impl PoseBelief {
    /// `pose` with σ_xy on x and y and σ_θ on the heading, uncorrelated. `field` names
    /// the request field in the error when a σ is not a positive finite number in range.
    pub fn from_sigmas(
        field: &str,
        pose: Pose2,
        sigma_xy: f64,
        sigma_theta: f64,
    ) -> Result<Self, LocusError> {
        for (name, v, hi) in [
            ("sigma_xy", sigma_xy, MAX_SIGMA_XY),
            ("sigma_theta", sigma_theta, MAX_SIGMA_THETA),
        ] {
            if !v.is_finite() || v <= 0.0 || v > hi {
                return Err(LocusError::invalid(
                    format!("{field}.{name}"),
                    format!("{v} is not in (0, {hi}]: it must be a positive number"),
                ));
            }
        }
        let (v, t) = (sigma_xy * sigma_xy, sigma_theta * sigma_theta);
        Ok(Self {
            pose,
            covariance: Matrix3::from_diagonal(&Vector3::new(v, v, t)),
        })
    }

    /// The lower Cholesky factor of the covariance: a draw is μ + L z.
    pub fn cholesky_factor(&self) -> Option<Matrix3<f64>> {
        nalgebra::Cholesky::new(self.covariance).map(|c| c.l())
    }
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
    fn reset(&mut self, pose: Option<PoseBelief>);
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
    pub initial: Option<PoseBelief>,
    /// MCL never uses the modeled ball (for with/without comparisons).
    pub ignore_modeled_ball: bool,
}

#[cfg(test)]
impl RobotSetup {
    pub fn new(kind: LocalizerKind, initial: Option<PoseBelief>) -> Self {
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
