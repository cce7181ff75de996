//! What the store keeps, as plain serde types (no gRPC, no filter internals): a
//! field's map and fusion mode (written once), and its state — robots with their
//! localizer, settings, last pose and frame order, and the ball — rewritten by every
//! snapshot. Every record carries `FORMAT_VERSION`, so a later format can read or
//! refuse an older one instead of misreading it.

use crate::ball::fusion::BallFusionMode;
use crate::estimate::{BallEstimate, PoseEstimate, Quality};
use crate::frame::validation::FrameOrder;
use crate::localizer::LocalizerKind;
use crate::session::robot::{FrameHistory, RobotSession};
use locus_field::geometry::{Pose2, Vec2};
use locus_field::map::FieldMap;
use nalgebra::{Matrix2, Matrix3};
use serde::{Deserialize, Serialize};

/// The record format; bumped when a record changes incompatibly.
pub(crate) const FORMAT_VERSION: u32 = 1;

/// A field as created: immutable, so written once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct FieldRecord {
    pub version: u32,
    pub map: FieldMap,
    pub fusion: BallFusionMode,
}

/// A field's robots and ball at `taken_at_us` (µs since the Unix epoch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct FieldState {
    pub version: u32,
    pub taken_at_us: u64,
    pub robots: Vec<RobotRecord>,
    pub ball: Option<BallRecord>,
}

/// Which localizer a robot runs, as stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum StoredLocalizer {
    Mcl,
    BorderKalman,
    BorderFixedGain,
}

impl From<LocalizerKind> for StoredLocalizer {
    fn from(kind: LocalizerKind) -> Self {
        match kind {
            LocalizerKind::Mcl => Self::Mcl,
            LocalizerKind::BorderKalman => Self::BorderKalman,
            LocalizerKind::BorderFixedGain => Self::BorderFixedGain,
        }
    }
}

impl From<StoredLocalizer> for LocalizerKind {
    fn from(kind: StoredLocalizer) -> Self {
        match kind {
            StoredLocalizer::Mcl => Self::Mcl,
            StoredLocalizer::BorderKalman => Self::BorderKalman,
            StoredLocalizer::BorderFixedGain => Self::BorderFixedGain,
        }
    }
}

/// One robot: registration, last pose belief and where its frames stood.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct RobotRecord {
    pub robot_id: String,
    pub team: String,
    pub localizer: StoredLocalizer,
    pub ignore_modeled_ball: bool,
    /// x, y, θ of the last pose estimate.
    pub pose: [f64; 3],
    /// Its 3×3 covariance, column-major.
    pub covariance: [f64; 9],
    /// Whether the robot had a pose at all (quality above UNKNOWN); a robot without
    /// one restarts globally.
    pub localized: bool,
    pub frames: u64,
    pub last_sequence: Option<u64>,
    pub last_capture_time_us: u64,
    pub order_sequence: Option<u64>,
    pub order_capture_time_us: Option<u64>,
    pub order_boot_id: u64,
}

impl RobotRecord {
    pub fn new(robot_id: &str, robot: &RobotSession) -> Self {
        let est = robot.localizer.estimate();
        let mut covariance = [0.0; 9];
        covariance.copy_from_slice(est.covariance.as_slice());
        let h = robot.history();
        Self {
            robot_id: robot_id.to_string(),
            team: robot.team.clone(),
            localizer: robot.kind.into(),
            ignore_modeled_ball: robot.ignore_modeled_ball,
            pose: [est.pose.x, est.pose.y, est.pose.theta],
            covariance,
            localized: est.quality != Quality::Unknown,
            frames: h.frames,
            last_sequence: h.last_sequence,
            last_capture_time_us: h.last_capture_time_us,
            order_sequence: h.order.last_sequence,
            order_capture_time_us: h.order.last_capture_time_us,
            order_boot_id: h.order.last_boot_id,
        }
    }

    /// The saved pose belief.
    pub fn estimate(&self) -> PoseEstimate {
        let covariance = Matrix3::from_column_slice(&self.covariance);
        PoseEstimate {
            pose: Pose2::new(self.pose[0], self.pose[1], self.pose[2]),
            covariance,
            entropy_bits: 0.0,
            quality: Quality::from_covariance(&covariance),
        }
    }

    pub fn history(&self) -> FrameHistory {
        FrameHistory {
            frames: self.frames,
            last_sequence: self.last_sequence,
            last_capture_time_us: self.last_capture_time_us,
            order: FrameOrder {
                last_sequence: self.order_sequence,
                last_capture_time_us: self.order_capture_time_us,
                last_boot_id: self.order_boot_id,
                stale: Default::default(),
            },
        }
    }
}

/// The shared ball's last estimate (dominant mode; the modes are not kept).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct BallRecord {
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    /// 2×2 position covariance, column-major.
    pub covariance: [f64; 4],
    pub entropy_bits: f64,
    pub last_update_us: u64,
    pub observed_at_us: Option<u64>,
}

impl BallRecord {
    /// The record of an available estimate; nothing for a ball not seen yet.
    pub fn new(b: &BallEstimate) -> Option<Self> {
        let mut covariance = [0.0; 4];
        covariance.copy_from_slice(b.covariance.as_slice());
        b.available.then_some(Self {
            position: [b.position.x, b.position.y],
            velocity: [b.velocity.x, b.velocity.y],
            covariance,
            entropy_bits: b.entropy_bits,
            last_update_us: b.last_update_us,
            observed_at_us: b.observed_at_us,
        })
    }

    pub fn estimate(&self) -> BallEstimate {
        BallEstimate {
            available: true,
            position: Vec2::new(self.position[0], self.position[1]),
            velocity: Vec2::new(self.velocity[0], self.velocity[1]),
            covariance: Matrix2::from_column_slice(&self.covariance),
            modes: Vec::new(),
            entropy_bits: self.entropy_bits,
            last_update_us: self.last_update_us,
            observed_at_us: self.observed_at_us,
        }
    }
}

/// Store-wide facts: the format and which `[[fields]]` ids were ever created, so a
/// configured field is created once and one deleted through the API stays deleted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct StoreMeta {
    pub version: u32,
    pub config_fields_seen: Vec<String>,
}

/// Everything read back at start.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct StoredFields {
    pub meta: StoreMeta,
    /// Each field with its last state (none if it was created after the last snapshot
    /// of state, which cannot happen with one transaction per snapshot, but is allowed).
    pub fields: Vec<(String, FieldRecord, Option<FieldState>)>,
}
