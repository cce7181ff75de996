//! Dead reckoning: the odometry motion model with its noise, shared by the localizers,
//! and the Gaussian pose belief the border-line filter pushes through it.

use super::PoseBelief;
use crate::estimate::{PoseEstimate, Quality};
use crate::particles::entropy::{pose_gaussian_entropy_bits, uniform_pose_entropy_bits};
use locus_field::geometry::{Odometry, Pose2, Rect};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Odometry noise: σ grows with the motion and never falls below a floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionNoise {
    /// σ of the translation per metre travelled.
    pub translation_per_m: f64,
    /// σ of the heading per radian turned.
    pub rotation_per_rad: f64,
    /// σ of the heading per metre travelled.
    pub rotation_per_m: f64,
    /// Floor of the translation σ per frame, m.
    pub translation_floor_m: f64,
    /// Floor of the heading σ per frame, rad.
    pub rotation_floor_rad: f64,
}

impl Default for MotionNoise {
    fn default() -> Self {
        Self {
            translation_per_m: 0.1,
            rotation_per_rad: 0.1,
            rotation_per_m: 0.05,
            translation_floor_m: 0.002,
            rotation_floor_rad: 0.002,
        }
    }
}

impl MotionNoise {
    /// Every σ finite and ≥ 0, so no NaN can reach a particle.
    pub fn validate(&self) -> Result<(), String> {
        locus_field::params::check_non_negative(
            "motion_noise",
            &[
                ("translation_per_m", self.translation_per_m),
                ("rotation_per_rad", self.rotation_per_rad),
                ("rotation_per_m", self.rotation_per_m),
                ("translation_floor_m", self.translation_floor_m),
                ("rotation_floor_rad", self.rotation_floor_rad),
            ],
        )
    }

    /// (σ_translation, σ_rotation) for one odometry step.
    pub fn sigmas(&self, odometry: &Odometry) -> (f64, f64) {
        let t = odometry.translation();
        let sigma_t = (self.translation_per_m * t).max(self.translation_floor_m);
        let sigma_r = (self.rotation_per_rad * odometry.dtheta.abs() + self.rotation_per_m * t)
            .max(self.rotation_floor_rad);
        (sigma_t, sigma_r)
    }
}

/// ∂ of `pose.moved(step)` by the pose (x, y, θ), for a pose heading θ (its sine and
/// cosine `(s, c)`, which the caller has at hand) and a step of (`dx`, `dy`) in its
/// frame.
pub(crate) fn moved_by_pose((s, c): (f64, f64), dx: f64, dy: f64) -> Matrix3<f64> {
    Matrix3::new(
        1.0,
        0.0,
        -s * dx - c * dy,
        0.0,
        1.0,
        c * dx - s * dy,
        0.0,
        0.0,
        1.0,
    )
}

/// Pushes a Gaussian pose belief through one odometry step (EKF prediction): the
/// motion model every localizer shares.
pub fn predict_gaussian(
    pose: &mut Pose2,
    cov: &mut Matrix3<f64>,
    odo: &Odometry,
    noise: &MotionNoise,
) {
    let (s, c) = pose.theta.sin_cos();
    // Jacobians of pose.moved(odo) with respect to the pose and to the odometry.
    let f = moved_by_pose((s, c), odo.dx, odo.dy);
    let g = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
    let (sigma_t, sigma_r) = noise.sigmas(odo);
    let q = Matrix3::from_diagonal(&Vector3::new(
        sigma_t * sigma_t,
        sigma_t * sigma_t,
        sigma_r * sigma_r,
    ));
    *cov = f * *cov * f.transpose() + g * q * g.transpose();
    *pose = pose.moved(odo);
}

/// The Gaussian belief a given pose with its σ starts.
pub fn gaussian_belief(p: &PoseBelief) -> (Pose2, Matrix3<f64>) {
    (p.pose, p.covariance)
}

/// The estimate of a Gaussian belief, or of "anywhere on the carpet" without one.
pub fn gaussian_estimate(belief: Option<&(Pose2, Matrix3<f64>)>, carpet: &Rect) -> PoseEstimate {
    let area = carpet.width() * carpet.height();
    match belief {
        Some((pose, cov)) => PoseEstimate {
            pose: *pose,
            covariance: *cov,
            entropy_bits: pose_gaussian_entropy_bits(cov, area),
            quality: Quality::from_covariance(cov),
        },
        None => {
            let c = carpet.centre();
            PoseEstimate {
                pose: Pose2::new(c.x, c.y, 0.0),
                covariance: Matrix3::from_diagonal(&Vector3::new(
                    carpet.width().powi(2) / 12.0,
                    carpet.height().powi(2) / 12.0,
                    (2.0 * PI).powi(2) / 12.0,
                )),
                entropy_bits: uniform_pose_entropy_bits(area),
                quality: Quality::Unknown,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_field::presets::four_legged_2005;

    #[test]
    fn odometry_moves_the_pose_and_grows_the_covariance() {
        let map = four_legged_2005();
        let start = PoseBelief::from_sigmas("t", Pose2::new(0.0, 0.0, PI / 2.0), 0.05, 0.05)
            .expect("valid sigmas");
        let (mut pose, mut cov) = gaussian_belief(&start);
        let before = gaussian_estimate(Some(&(pose, cov)), &map.carpet);
        let odometry = Odometry {
            dx: 0.1,
            dy: 0.0,
            dtheta: 0.0,
        };
        for _ in 0..10 {
            predict_gaussian(&mut pose, &mut cov, &odometry, &MotionNoise::default());
        }
        let after = gaussian_estimate(Some(&(pose, cov)), &map.carpet);
        assert!((after.pose.x - 0.0).abs() < 1e-9);
        assert!((after.pose.y - 1.0).abs() < 1e-9);
        assert!(after.covariance[(1, 1)] > before.covariance[(1, 1)]);
        assert!(after.entropy_bits > before.entropy_bits);
        assert_eq!(before.quality, Quality::Good);

        let global = gaussian_estimate(None, &map.carpet);
        assert_eq!(global.quality, Quality::Unknown);
        assert!((global.entropy_bits - uniform_pose_entropy_bits(24.0)).abs() < 1e-9);
    }
}
