//! What one robot saw in one camera image, after validation against the field map.
//!
//! `FrameInput` is the raw form (ids as strings, as a client sends them);
//! `validation::validate_frame` turns it into a `Frame` whose ids are indices into
//! the map and whose numbers are all finite and in range.

pub(crate) mod validation;

use locus_field::geometry::{Odometry, Vec2};

/// The ball in one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BallPercept {
    pub bearing: f64,
    pub distance: f64,
    /// The client read the distance from the ball's width (the proto's
    /// `distance_from_width`): its σ grows with d² and is Table 1's at the reference
    /// distance (`SensorModel::ball_distance_sigma`). Unlike a flag's `width_derived`,
    /// which the server infers from a missing distance, the client says so.
    pub width_derived: bool,
}

/// A beacon seen in one image: bearings of its left and right edge.
#[derive(Debug, Clone, PartialEq)]
pub struct FlagPerceptInput {
    pub landmark_id: String,
    pub left_bearing: f64,
    pub right_bearing: f64,
    pub distance: Option<f64>,
}

/// A goal seen in one image; either post may be missing.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalPerceptInput {
    pub goal_id: String,
    pub left_post_bearing: Option<f64>,
    pub right_post_bearing: Option<f64>,
}

/// A border-line segment in the robot frame, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineSegment {
    pub start: Vec2,
    pub end: Vec2,
}

/// A goal seen by a border-line robot: the bearing of its centre.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalSightingInput {
    pub goal_id: String,
    pub bearing: f64,
}

/// A frame as the client sent it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameInput {
    pub sequence: u64,
    pub capture_time_us: u64,
    /// The robot software's run (0: not given); a change is a reboot.
    pub boot_id: u64,
    pub odometry: Odometry,
    pub ball: Option<BallPercept>,
    pub flags: Vec<FlagPerceptInput>,
    pub goals: Vec<GoalPerceptInput>,
    pub border_lines: Vec<LineSegment>,
    pub goal_sighting: Option<GoalSightingInput>,
}

/// A validated beacon percept; `distance` is measured or derived from the width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlagPercept {
    pub landmark: usize,
    pub left_bearing: f64,
    pub right_bearing: f64,
    pub distance: f64,
    /// `distance` was derived from the angular width (the client sent none), so its σ
    /// grows with the square of the distance.
    pub width_derived: bool,
}

impl FlagPercept {
    /// The exact percept of beacon `landmark` seen from `pose` with its distance derived
    /// from the width, for tests and benchmarks (`None` from inside the beacon).
    pub fn seen_from(
        map: &locus_field::map::FieldMap,
        pose: &locus_field::geometry::Pose2,
        landmark: usize,
    ) -> Option<Self> {
        let v = locus_field::observation::flag_view(pose, &map.landmarks[landmark])?;
        Some(Self {
            landmark,
            left_bearing: v.left_bearing,
            right_bearing: v.right_bearing,
            distance: v.distance,
            width_derived: true,
        })
    }

    /// Bearing of the beacon's centre (mean of its edges).
    pub fn bearing(&self) -> f64 {
        locus_field::geometry::normalize_angle(
            self.right_bearing
                + 0.5
                    * locus_field::geometry::normalize_angle(
                        self.left_bearing - self.right_bearing,
                    ),
        )
    }
}

/// A validated goal percept (at least one post present).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalPercept {
    pub goal: usize,
    pub left_post_bearing: Option<f64>,
    pub right_post_bearing: Option<f64>,
}

/// The landmarks of one image that each fix a point of the robot's view: a beacon,
/// or a goal with both posts. Two of them pin where the robot stands by themselves.
pub(crate) fn pose_landmarks(flags: &[FlagPercept], goals: &[GoalPercept]) -> usize {
    flags.len()
        + goals
            .iter()
            .filter(|g| g.left_post_bearing.is_some() && g.right_post_bearing.is_some())
            .count()
}

/// A validated goal sighting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalSighting {
    pub goal: usize,
    pub bearing: f64,
}

/// A validated frame: every number finite and in range, every id resolved.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    pub sequence: u64,
    pub capture_time_us: u64,
    /// Server receive time, µs since the Unix epoch.
    pub receive_time_us: u64,
    pub odometry: Odometry,
    pub ball: Option<BallPercept>,
    pub flags: Vec<FlagPercept>,
    pub goals: Vec<GoalPercept>,
    pub border_lines: Vec<LineSegment>,
    pub goal_sighting: Option<GoalSighting>,
}
