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
    // Cholesky: None for a covariance that is not positive definite.
    let nees = err.dot(&sigma.cholesky()?.solve(&err));
    nees.is_finite().then_some(nees)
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
    proto::BallPercept {
        bearing,
        distance,
        distance_from_width: false,
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(pose: Pose, c: proto::Covariance3) -> proto::Estimate {
        proto::Estimate {
            pose: Some(proto::PoseEstimate {
                pose: Some(convert::pose2(&pose)),
                covariance: Some(c),
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[test]
    fn pose_nees_is_the_error_squared_in_units_of_the_reported_sigma() {
        let truth = Pose::new(1.0, -0.5, 3.1);
        // 0.2 m off in x at σ 0.1 (z = 2), 0.1 m in y at σ 0.05 (z = 2), and 0.1 rad
        // across ±π at σ 0.1 (z = 1): 4 + 4 + 1.
        let est = Pose::new(1.2, -0.4, normalize_angle(3.1 + 0.1));
        let diagonal = proto::Covariance3 {
            xx: 0.01,
            yy: 0.0025,
            tt: 0.01,
            ..Default::default()
        };
        let nees = pose_nees(&estimate(est, diagonal), &truth).unwrap();
        assert!((nees - 9.0).abs() < 1e-9, "{nees}");
        // Correlated x and y: an error along the long axis of the ellipse counts less
        // than the same error across it.
        let correlated = proto::Covariance3 {
            xx: 0.01,
            xy: 0.009,
            yy: 0.01,
            tt: 0.01,
            ..Default::default()
        };
        let along = Pose::new(1.1, -0.4, 3.1);
        let across = Pose::new(1.1, -0.6, 3.1);
        let (a, b) = (
            pose_nees(&estimate(along, correlated), &truth).unwrap(),
            pose_nees(&estimate(across, correlated), &truth).unwrap(),
        );
        // eᵀΣ⁻¹e for e = 0.1·(1, ±1): 0.02 / (0.01 ± 0.009).
        assert!((a - 0.02 / 0.019).abs() < 1e-9 && (b - 0.02 / 0.001).abs() < 1e-6);
        // An x–θ correlation in its own slot (xt, not yt): an error along (1, 0, 1)
        // runs along it, one along (0, 1, 1) does not (a swapped xt / yt fails both).
        let heading_xy = proto::Covariance3 {
            xx: 0.01,
            xt: 0.009,
            yy: 0.01,
            tt: 0.01,
            ..Default::default()
        };
        let e = 0.1;
        let x_and_turn = Pose::new(1.0 + e, -0.5, normalize_angle(3.1 + e));
        let y_and_turn = Pose::new(1.0, -0.5 + e, normalize_angle(3.1 + e));
        let (a, b) = (
            pose_nees(&estimate(x_and_turn, heading_xy), &truth).unwrap(),
            pose_nees(&estimate(y_and_turn, heading_xy), &truth).unwrap(),
        );
        // (x, θ) = (e, e) along the eigenvector (1, 1) of [[0.01, 0.009], [0.009, 0.01]]:
        // 2e²/0.019. (y, θ) = (e, e): e²/0.01 for y, and for θ alone (x held) the
        // conditional information 0.01 / (0.01² − 0.009²).
        assert!((a - 2.0 * e * e / 0.019).abs() < 1e-9, "{a}");
        let theta_information = 0.01 / (0.01f64.powi(2) - 0.009f64.powi(2));
        assert!(
            (b - e * e * (1.0 / 0.01 + theta_information)).abs() < 1e-6,
            "{b}"
        );
        // No covariance, or a singular one: no NEES.
        let mut none = estimate(est, diagonal);
        none.pose.as_mut().unwrap().covariance = None;
        assert_eq!(pose_nees(&none, &truth), None);
        assert_eq!(
            pose_nees(&estimate(est, proto::Covariance3::default()), &truth),
            None
        );
    }
}
