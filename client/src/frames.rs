//! Building frames from a true pose on a known map: exact percepts, for tests, the
//! load generator and (with noise added) the simulator. Poses and the observation
//! model are `locus-field`'s; this module only turns them into messages.

use crate::proto;
use locus_field::observation::{edges, half_width};
use locus_proto::convert;

pub use locus_field::geometry::{Pose2 as Pose, Vec2, normalize_angle};

/// The estimated pose and its entropy (bits) in a server `Estimate`.
pub fn pose_from_estimate(e: &proto::Estimate) -> (Pose, f64) {
    let p = e.pose.unwrap_or_default();
    let q = p.pose.unwrap_or_default();
    (convert::pose2_from_proto(&q), p.entropy_bits)
}

/// The truth's normalized estimation error squared (NEES) under the pose covariance
/// the server reported: eᵀ Σ⁻¹ e over (x, y, θ), the heading error wrapped to (−π, π].
/// A consistent estimator gives χ² with 3 degrees of freedom (mean 3, ≤ 14.16 in 99.73 %
/// of frames). None without a covariance or with a singular one.
pub fn pose_nees(e: &proto::Estimate, truth: &Pose) -> Option<f64> {
    let p = e.pose.as_ref()?;
    let c = p.covariance.as_ref()?;
    let (est, _) = pose_from_estimate(e);
    let sigma = nalgebra::Matrix3::new(
        c.xx, c.xy, c.xt, //
        c.xy, c.yy, c.yt, //
        c.xt, c.yt, c.tt,
    );
    let err = nalgebra::Vector3::new(
        est.x - truth.x,
        est.y - truth.y,
        normalize_angle(est.theta - truth.theta),
    );
    let nees = err.dot(&(sigma.try_inverse()? * err));
    (nees.is_finite() && nees >= 0.0).then_some(nees)
}

/// `pose` with its σ, to start or reset a robot's localizer.
pub fn pose_with_sigma(pose: &Pose, sigma_xy: f64, sigma_theta: f64) -> proto::PoseWithSigma {
    proto::PoseWithSigma {
        pose: Some(convert::pose2(pose)),
        sigma_xy,
        sigma_theta,
    }
}

/// The odometry message (robot frame of `from`) that leads to `to`.
pub fn odometry_between(from: &Pose, to: &Pose) -> proto::Odometry {
    convert::odometry(&from.odometry_to(to))
}

/// The exact ball percept of a ball at (x, y).
pub fn ball_percept(pose: &Pose, x: f64, y: f64) -> proto::BallPercept {
    let (bearing, distance) = pose.observe(Vec2::new(x, y));
    proto::BallPercept { bearing, distance }
}

/// The exact flag percept (edge bearings) of a beacon; `None` from inside it.
pub fn flag_percept(pose: &Pose, landmark: &proto::Landmark) -> Option<proto::FlagPercept> {
    let (bearing, distance) = pose.observe(convert::point(landmark.position));
    if distance <= landmark.radius {
        return None;
    }
    let (left_bearing, right_bearing) = edges(bearing, half_width(landmark.radius, distance));
    Some(proto::FlagPercept {
        landmark_id: landmark.id.clone(),
        left_bearing,
        right_bearing,
        distance: None,
    })
}

/// The exact goal percept (post bearings) of a goal.
pub fn goal_percept(pose: &Pose, goal: &proto::Goal) -> Option<proto::GoalPercept> {
    let (l, r) = (goal.left_post?, goal.right_post?);
    Some(proto::GoalPercept {
        goal_id: goal.id.clone(),
        left_post_bearing: Some(pose.observe(Vec2::new(l.x, l.y)).0),
        right_post_bearing: Some(pose.observe(Vec2::new(r.x, r.y)).0),
    })
}
