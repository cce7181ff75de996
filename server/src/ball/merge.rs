//! The paper's baseline ball model (BELIEF_MERGE): each robot tracks the ball
//! egocentrically, turns it into field coordinates through its own self-localization
//! belief, and the field merges the robots' distributions (belief fusion, not sensor
//! fusion).

use crate::estimate::BallEstimate;
use crate::frame::BallPercept;
use crate::particles::summary::ball_estimate;
use locus_field::geometry::{Odometry, Pose2, Vec2};
use locus_field::sensor_model::SensorModel;
use nalgebra::{Matrix2, Rotation2};

/// A robot's egocentric ball: a Kalman filter on the ball's robot-frame position.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoBall {
    pub position: Vec2,
    pub covariance: Matrix2<f64>,
    pub seen: bool,
}

/// Growth of the egocentric ball's variance per frame, m².
const EGO_PROCESS_VARIANCE: f64 = 0.0004;

impl Default for EgoBall {
    fn default() -> Self {
        Self {
            position: Vec2::zeros(),
            covariance: Matrix2::identity(),
            seen: false,
        }
    }
}

impl EgoBall {
    /// Moves the ball into the robot frame after `odometry` (the ball stays put).
    pub fn predict(&mut self, odometry: &Odometry) {
        if !self.seen {
            return;
        }
        let r = Rotation2::new(-odometry.dtheta).into_inner();
        self.position = r * (self.position - Vec2::new(odometry.dx, odometry.dy));
        self.covariance = r * self.covariance * r.transpose()
            + Matrix2::from_diagonal_element(EGO_PROCESS_VARIANCE);
    }

    /// Fuses one ball percept (radial and lateral σ from the sensor model).
    pub fn update(&mut self, percept: &BallPercept, sm: &SensorModel) {
        let (s, c) = percept.bearing.sin_cos();
        let z = Vec2::new(c, s) * percept.distance;
        let radial = sm.ball_distance_sigma(percept.distance, percept.width_derived);
        let lateral = percept.distance * sm.ball.angle_sigma_rad;
        let rot = Matrix2::new(c, -s, s, c);
        let r = rot * Matrix2::new(radial * radial, 0.0, 0.0, lateral * lateral) * rot.transpose();
        if !self.seen {
            self.position = z;
            self.covariance = r;
            self.seen = true;
            return;
        }
        let Some(inv) = (self.covariance + r).try_inverse() else {
            return;
        };
        let k = self.covariance * inv;
        self.position += k * (z - self.position);
        self.covariance = (Matrix2::identity() - k) * self.covariance;
    }
}

/// Ball points in field coordinates from one robot: its pose samples ⊕ its ego ball.
pub fn field_points(ego: &EgoBall, poses: &[(Pose2, f64)]) -> Vec<(Vec2, f64)> {
    let total: f64 = poses.iter().map(|p| p.1).sum::<f64>().max(1e-300);
    poses
        .iter()
        .map(|(pose, w)| (pose.to_field(ego.position), w / total))
        .collect()
}

/// The merged belief: the union of every robot's field-frame ball distribution, each
/// robot's share weighted equally.
pub fn merged_estimate(
    per_robot: &[Vec<(Vec2, f64)>],
    last_update_us: u64,
    mode_radius: f64,
    mode_threshold: f64,
) -> (BallEstimate, Vec<(Vec2, f64)>) {
    let robots = per_robot.iter().filter(|p| !p.is_empty()).count();
    if robots == 0 {
        return (BallEstimate::unavailable(), Vec::new());
    }
    let mut points = Vec::new();
    for p in per_robot.iter().filter(|p| !p.is_empty()) {
        points.extend(p.iter().map(|(q, w)| (*q, w / robots as f64)));
    }
    let xs: Vec<f64> = points.iter().map(|p| p.0.x).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.0.y).collect();
    let ws: Vec<f64> = points.iter().map(|p| p.1).collect();
    let estimate = ball_estimate(
        &xs,
        &ys,
        &ws,
        mode_radius,
        mode_threshold,
        last_update_us,
        |_| Vec2::zeros(),
    );
    (estimate, points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ego_ball_follows_odometry_and_percepts() {
        let sm = SensorModel::default();
        let mut ego = EgoBall::default();
        ego.update(
            &BallPercept {
                bearing: 0.0,
                distance: 1.0,
                width_derived: false,
            },
            &sm,
        );
        ego.predict(&Odometry {
            dx: 0.5,
            dy: 0.0,
            dtheta: std::f64::consts::FRAC_PI_2,
        });
        // Half a metre closer and turned left: the ball is now on the right.
        assert!(
            (ego.position - Vec2::new(0.0, -0.5)).norm() < 1e-9,
            "{:?}",
            ego.position
        );
    }

    #[test]
    fn merge_of_two_well_localized_robots_agrees_with_the_truth() {
        let ball = Vec2::new(0.55, 0.45);
        let a = Pose2::new(0.0, 0.0, 0.0);
        let b = Pose2::new(1.0, 1.0, std::f64::consts::PI);
        let ego = |pose: &Pose2| EgoBall {
            position: pose.to_robot(ball),
            covariance: Matrix2::identity() * 0.01,
            seen: true,
        };
        let pa = field_points(&ego(&a), &[(a, 1.0)]);
        let pb = field_points(&ego(&b), &[(b, 1.0)]);
        let (e, points) = merged_estimate(&[pa, pb], 1, 0.3, 0.1);
        assert_eq!(points.len(), 2);
        assert!((e.position - ball).norm() < 1e-9);
        assert_eq!(e.entropy_bits, 0.0);
    }
}
