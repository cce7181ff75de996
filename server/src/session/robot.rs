//! One robot of a field session: its localizer, its egocentric ball for the
//! belief-merge baseline, and where its frame order stands.

use crate::ball::merge::EgoBall;
use crate::error::LocusError;
use crate::estimate::PoseEstimate;
use crate::frame::LineSegment;
use crate::frame::validation::FrameOrder;
use crate::localizer::{LocalizerKind, PoseBelief, RobotSetup, SelfLocalizer};
use locus_field::geometry::Pose2;
use locus_field::map::FieldMap;
use std::f64::consts::PI;

pub(crate) struct RobotSession {
    pub team: String,
    pub kind: LocalizerKind,
    /// MCL never uses the modeled ball (the registration's setting).
    pub ignore_modeled_ball: bool,
    pub localizer: Box<dyn SelfLocalizer>,
    pub frames: u64,
    pub last_sequence: Option<u64>,
    pub last_capture_time_us: u64,
    /// What the next frame is ordered against (cleared by ResetRobot).
    pub order: FrameOrder,
    /// The robot's egocentric ball, for BELIEF_MERGE.
    pub ego_ball: EgoBall,
    /// Border lines of the last accepted frame (robot frame), for the monitor.
    pub last_border_lines: Vec<LineSegment>,
}

/// Where a restored robot's frames stood when it was saved.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct FrameHistory {
    pub frames: u64,
    pub last_sequence: Option<u64>,
    pub last_capture_time_us: u64,
    pub order: FrameOrder,
}

/// A robot as GetWorld and RegisterRobot report it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RobotSnapshot {
    pub robot_id: String,
    pub team: String,
    pub kind: LocalizerKind,
    pub pose: PoseEstimate,
    pub frames: u64,
    pub last_sequence: u64,
    pub last_capture_time_us: u64,
    pub particles: Vec<(Pose2, f64)>,
    pub last_border_lines: Vec<LineSegment>,
}

impl RobotSession {
    pub fn new(team: &str, setup: RobotSetup, localizer: Box<dyn SelfLocalizer>) -> Self {
        Self {
            ego_ball: EgoBall::default(),
            team: team.to_string(),
            kind: setup.kind,
            ignore_modeled_ball: setup.ignore_modeled_ball,
            localizer,
            frames: 0,
            last_sequence: None,
            last_capture_time_us: 0,
            order: FrameOrder::default(),
            last_border_lines: Vec::new(),
        }
    }

    /// Records an accepted frame: it is what the next one is ordered against.
    pub fn accepted(&mut self, sequence: u64, capture_time_us: u64, boot_id: u64) {
        self.frames += 1;
        self.last_sequence = Some(sequence);
        self.last_capture_time_us = capture_time_us;
        self.order = FrameOrder {
            last_sequence: Some(sequence),
            last_capture_time_us: Some(capture_time_us),
            last_boot_id: if boot_id != 0 {
                boot_id
            } else {
                self.order.last_boot_id
            },
            stale: Default::default(),
        };
    }

    /// Its frame counters and order, as a snapshot keeps them.
    pub fn history(&self) -> FrameHistory {
        FrameHistory {
            frames: self.frames,
            last_sequence: self.last_sequence,
            last_capture_time_us: self.last_capture_time_us,
            order: self.order,
        }
    }

    /// The robot with up to `particles` particles of its belief.
    pub fn snapshot(&self, robot_id: &str, particles: usize) -> RobotSnapshot {
        RobotSnapshot {
            robot_id: robot_id.to_string(),
            team: self.team.clone(),
            kind: self.kind,
            pose: self.localizer.estimate(),
            frames: self.frames,
            last_sequence: self.last_sequence.unwrap_or(0),
            last_capture_time_us: self.last_capture_time_us,
            particles: if particles > 0 {
                self.localizer.sample_particles(particles)
            } else {
                Vec::new()
            },
            last_border_lines: self.last_border_lines.clone(),
        }
    }
}

/// Checks a start or reset pose: finite, near the carpet, a positive definite
/// covariance (its σ were checked where the request was read).
pub(crate) fn validate_pose(field: &str, p: &PoseBelief, map: &FieldMap) -> Result<(), LocusError> {
    let margin = 1.0;
    let c = &map.carpet;
    for (name, v, lo, hi) in [
        ("pose.x", p.pose.x, c.x_min - margin, c.x_max + margin),
        ("pose.y", p.pose.y, c.y_min - margin, c.y_max + margin),
        ("pose.theta", p.pose.theta, -PI, PI),
    ] {
        if !v.is_finite() {
            return Err(LocusError::invalid(
                format!("{field}.{name}"),
                format!("{v} is not a finite number"),
            ));
        }
        if v < lo || v > hi {
            return Err(LocusError::invalid(
                format!("{field}.{name}"),
                format!("{v} is outside [{lo}, {hi}]"),
            ));
        }
    }
    if p.covariance.iter().any(|v| !v.is_finite()) || p.cholesky_factor().is_none() {
        return Err(LocusError::invalid(
            format!("{field}.sigma_xy"),
            "the pose's covariance must be finite and positive definite (sigma_xy and sigma_theta greater than 0)",
        ));
    }
    Ok(())
}
