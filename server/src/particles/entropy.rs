//! Entropy in bits of beliefs, measured on a histogram so that particle sets and
//! Gaussians are comparable (cell sizes are part of the API contract).

use nalgebra::Matrix3;
use std::f64::consts::{E, PI, TAU};

/// Pose histogram cell: 0.1 m × 0.1 m × 10°.
pub const POSE_CELL_XY: f64 = 0.1;
pub const POSE_CELL_THETA: f64 = TAU / 36.0;
/// Ball histogram cell: 0.1 m × 0.1 m.
pub const BALL_CELL_XY: f64 = 0.1;

/// Entropy in bits of a histogram given by its (unnormalized) cell weights.
pub fn histogram_entropy_bits(weights: impl IntoIterator<Item = f64>) -> f64 {
    let w: Vec<f64> = weights.into_iter().filter(|w| *w > 0.0).collect();
    let total: f64 = w.iter().sum();
    if total <= 0.0 {
        return 0.0;
    }
    -w.iter()
        .map(|x| {
            let p = x / total;
            p * p.log2()
        })
        .sum::<f64>()
}

/// Approximate histogram entropy of a Gaussian: its differential entropy less log2 of
/// the cell volume, clamped to [0, max_bits] (max_bits: a uniform belief over the space).
/// `det` is the covariance determinant, `dims` its dimension.
pub fn gaussian_entropy_bits(det: f64, dims: usize, cell_volume: f64, max_bits: f64) -> f64 {
    if !det.is_finite() || det <= 0.0 {
        return if det.is_finite() { 0.0 } else { max_bits };
    }
    let n = dims as f64;
    let h = 0.5 * ((2.0 * PI * E).powf(n) * det).log2() - cell_volume.log2();
    h.clamp(0.0, max_bits)
}

/// Bits of a uniform pose belief over a carpet of `area` m².
pub fn uniform_pose_entropy_bits(area: f64) -> f64 {
    (area / (POSE_CELL_XY * POSE_CELL_XY) * (TAU / POSE_CELL_THETA))
        .max(1.0)
        .log2()
}

/// Histogram entropy of a pose Gaussian.
pub fn pose_gaussian_entropy_bits(cov: &Matrix3<f64>, carpet_area: f64) -> f64 {
    gaussian_entropy_bits(
        cov.determinant(),
        3,
        POSE_CELL_XY * POSE_CELL_XY * POSE_CELL_THETA,
        uniform_pose_entropy_bits(carpet_area),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_histogram_has_log2_n_bits() {
        assert!((histogram_entropy_bits([1.0; 8]) - 3.0).abs() < 1e-12);
        assert_eq!(histogram_entropy_bits([5.0]), 0.0);
    }

    #[test]
    fn wide_gaussians_clamp_to_uniform() {
        let area = 24.0;
        let huge = Matrix3::from_diagonal_element(1e6);
        let max = uniform_pose_entropy_bits(area);
        assert_eq!(pose_gaussian_entropy_bits(&huge, area), max);
        let tight = Matrix3::from_diagonal_element(1e-8);
        assert_eq!(pose_gaussian_entropy_bits(&tight, area), 0.0);
        let mid = Matrix3::from_diagonal(&nalgebra::Vector3::new(0.04, 0.04, 0.01));
        let h = pose_gaussian_entropy_bits(&mid, area);
        assert!(h > 0.0 && h < max);
    }
}
