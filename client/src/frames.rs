//! Building frames from a true pose on a known map: exact percepts, for tests, the
//! load generator and (with noise added) the simulator.

use crate::proto;

/// A pose in the field frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose {
    /// The estimated pose and its entropy (bits) in a server `Estimate`.
    pub fn from_estimate(e: &proto::Estimate) -> (Pose, f64) {
        let p = e.pose.unwrap_or_default();
        let q = p.pose.unwrap_or_default();
        (
            Pose {
                x: q.x,
                y: q.y,
                theta: q.theta,
            },
            p.entropy_bits,
        )
    }

    /// This pose with its σ, to start or reset a robot's localizer.
    pub fn with_sigma(&self, sigma_xy: f64, sigma_theta: f64) -> proto::PoseWithSigma {
        proto::PoseWithSigma {
            pose: Some(proto::Pose2 {
                x: self.x,
                y: self.y,
                theta: self.theta,
            }),
            sigma_xy,
            sigma_theta,
        }
    }

    /// Bearing (robot frame, counter-clockwise positive) and distance of a field point.
    pub fn observe(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.x, y - self.y);
        let bearing = normalize(dy.atan2(dx) - self.theta);
        (bearing, dx.hypot(dy))
    }

    /// The odometry (robot frame of `self`) that leads to `next`.
    pub fn odometry_to(&self, next: &Pose) -> proto::Odometry {
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (next.x - self.x, next.y - self.y);
        proto::Odometry {
            dx: c * dx + s * dy,
            dy: -s * dx + c * dy,
            dtheta: normalize(next.theta - self.theta),
        }
    }
}

/// Wraps an angle into (−π, π].
pub fn normalize(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut a = a.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

/// The exact ball percept of a ball at (x, y).
pub fn ball_percept(pose: &Pose, x: f64, y: f64) -> proto::BallPercept {
    let (bearing, distance) = pose.observe(x, y);
    proto::BallPercept { bearing, distance }
}

/// The exact flag percept (edge bearings) of a beacon.
pub fn flag_percept(pose: &Pose, landmark: &proto::Landmark) -> Option<proto::FlagPercept> {
    let p = landmark.position?;
    let (bearing, distance) = pose.observe(p.x, p.y);
    if distance <= landmark.radius {
        return None;
    }
    let half = (landmark.radius / distance).asin();
    Some(proto::FlagPercept {
        landmark_id: landmark.id.clone(),
        left_bearing: normalize(bearing + half),
        right_bearing: normalize(bearing - half),
        distance: None,
    })
}

/// The exact goal percept (post bearings) of a goal.
pub fn goal_percept(pose: &Pose, goal: &proto::Goal) -> Option<proto::GoalPercept> {
    let (l, r) = (goal.left_post?, goal.right_post?);
    Some(proto::GoalPercept {
        goal_id: goal.id.clone(),
        left_post_bearing: Some(pose.observe(l.x, l.y).0),
        right_post_bearing: Some(pose.observe(r.x, r.y).0),
    })
}
