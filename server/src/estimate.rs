//! What the server knows after a frame: pose and ball beliefs in summary form.

use locus_field::geometry::{Pose2, Vec2};
use nalgebra::{Matrix2, Matrix3};

/// Localization quality by the spread of the pose belief (thresholds in the .proto).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Quality {
    Unknown,
    Poor,
    Ok,
    Good,
}

/// (σ_xy, σ_θ) of a pose covariance: σ_xy along the position's larger axis.
pub fn pose_sigmas(cov: &Matrix3<f64>) -> (f64, f64) {
    let xy = cov.fixed_view::<2, 2>(0, 0).into_owned();
    (
        largest_eigenvalue(&xy).max(0.0).sqrt(),
        cov[(2, 2)].max(0.0).sqrt(),
    )
}

impl Quality {
    /// GOOD: σ_xy ≤ 0.10 m and σ_θ ≤ 0.10 rad; OK: ≤ 0.30 m and ≤ 0.30 rad; POOR: σ_xy ≤ 1 m.
    pub fn from_covariance(cov: &Matrix3<f64>) -> Quality {
        let (sigma_xy, sigma_t) = pose_sigmas(cov);
        if !sigma_xy.is_finite() || !sigma_t.is_finite() {
            Quality::Unknown
        } else if sigma_xy <= 0.10 && sigma_t <= 0.10 {
            Quality::Good
        } else if sigma_xy <= 0.30 && sigma_t <= 0.30 {
            Quality::Ok
        } else if sigma_xy <= 1.0 {
            Quality::Poor
        } else {
            Quality::Unknown
        }
    }
}

/// Largest eigenvalue of a symmetric 2×2 matrix.
pub fn largest_eigenvalue(m: &Matrix2<f64>) -> f64 {
    eigenvalues_2x2(m).0
}

/// σ along the larger and the smaller principal axis of a 2-D covariance, and the
/// unit direction of the larger.
pub fn principal_axes(cov: &Matrix2<f64>) -> (f64, f64, Vec2) {
    let (larger, smaller) = eigenvalues_2x2(cov);
    let b = 0.5 * (cov[(0, 1)] + cov[(1, 0)]);
    let angle = 0.5 * (2.0 * b).atan2(cov[(0, 0)] - cov[(1, 1)]);
    (
        larger.max(0.0).sqrt(),
        smaller.max(0.0).sqrt(),
        Vec2::new(angle.cos(), angle.sin()),
    )
}

/// Eigenvalues (larger, smaller) of a symmetric 2×2 matrix, in closed form.
fn eigenvalues_2x2(m: &Matrix2<f64>) -> (f64, f64) {
    let a = m[(0, 0)];
    let d = m[(1, 1)];
    let b = 0.5 * (m[(0, 1)] + m[(1, 0)]);
    let mean = 0.5 * (a + d);
    let half_gap = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    (mean + half_gap, mean - half_gap)
}

/// A robot's pose belief.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    pub pose: Pose2,
    pub covariance: Matrix3<f64>,
    pub entropy_bits: f64,
    pub quality: Quality,
}

/// One mode of the ball belief.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BallMode {
    pub position: Vec2,
    pub covariance: Matrix2<f64>,
    pub weight: f64,
}

/// The shared ball belief of a field.
#[derive(Debug, Clone, PartialEq)]
pub struct BallEstimate {
    pub available: bool,
    pub position: Vec2,
    pub velocity: Vec2,
    pub covariance: Matrix2<f64>,
    pub modes: Vec<BallMode>,
    pub entropy_bits: f64,
    /// Server receive time of the last frame that updated it, µs since the Unix epoch.
    pub last_update_us: u64,
    /// Capture time (robot clock, µs) of the newest frame that updated it, where the
    /// model keeps one: how stale the belief is for a robot's frame.
    pub observed_at_us: Option<u64>,
}

impl BallEstimate {
    /// Nothing known yet.
    pub fn unavailable() -> Self {
        Self {
            available: false,
            position: Vec2::zeros(),
            velocity: Vec2::zeros(),
            covariance: Matrix2::zeros(),
            modes: Vec::new(),
            entropy_bits: 0.0,
            last_update_us: 0,
            observed_at_us: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quality_follows_documented_thresholds() {
        let q = |sxy: f64, st: f64| {
            Quality::from_covariance(&Matrix3::from_diagonal(&nalgebra::Vector3::new(
                sxy * sxy,
                sxy * sxy * 0.5,
                st * st,
            )))
        };
        assert_eq!(q(0.05, 0.05), Quality::Good);
        assert_eq!(q(0.2, 0.05), Quality::Ok);
        assert_eq!(q(0.05, 0.5), Quality::Poor);
        assert_eq!(q(2.0, 0.1), Quality::Unknown);
    }

    #[test]
    fn eigenvalue_of_rotated_covariance() {
        // diag(4, 1) rotated by 30°.
        let r = nalgebra::Rotation2::new(std::f64::consts::FRAC_PI_6).into_inner();
        let m = r * Matrix2::new(4.0, 0.0, 0.0, 1.0) * r.transpose();
        assert!((largest_eigenvalue(&m) - 4.0).abs() < 1e-9);
    }
}
