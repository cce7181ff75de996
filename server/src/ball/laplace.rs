//! The dominant ball mode's covariance as a Laplace approximation: the information
//! (inverse covariance) that the relations applied so far put at the mode, decayed by
//! the process noise the filter actually adds.
//!
//! Why not the particles' own spread: after a second of frames the resampled set is a
//! few ancestors blurred by the roughening (≈ 8 mm), far tighter than what the data
//! say — over random placements the truth lay beyond 3σ of a weight-1.0 mode in about
//! a third of the trials. The information form instead adds, per relation, the
//! curvature of its cost at the mode (so a circle informs only across itself, and two
//! loci meeting at a shallow angle leave the mode long along them), and widens by the
//! random walk and roughening between frames, as the particle set does, so old frames
//! are forgotten at the filter's own rate.
//!
//! Scaled by the relations' own verdict (the Birge ratio of weighted least squares):
//! the mean z² of the relations at the mode, when above 1, says the data disagree
//! there more than their σ allow (a relation the mode leaves as an outlier, σ too
//! small for the real noise), and the covariance grows by that factor.

use crate::ball::relations::Relation;
use crate::particles::likelihood::OUTLIER_Z2;
use locus_field::geometry::Vec2;
use nalgebra::Matrix2;

/// Step of the numerical curvature, m: well below any relation's σ, above the chord
/// error of a sampled goal locus.
const STEP_M: f64 = 0.01;

/// Smallest eigenvalue (1/m²) of an information matrix that counts as pinning the
/// ball in every direction (σ ≤ 3 m along its weakest axis).
const MIN_INFORMATION: f64 = 1.0 / 9.0;

/// Per relation, the weight left of the earlier relations' z² in the Birge ratio
/// (≈ the last 100 relations count).
const RESIDUAL_MEMORY: f64 = 0.99;

/// Information about the ball at one place, the dominant mode's.
#[derive(Debug, Clone, Default)]
pub(crate) struct ModeInformation {
    /// The mode it was accumulated at; None before the first relation.
    anchor: Option<Vec2>,
    info: Matrix2<f64>,
    /// Decayed sum of the relations' z² at the mode (each capped at the outlier
    /// level) and their decayed count.
    z2_sum: f64,
    count: f64,
}

impl ModeInformation {
    /// Forget everything (the ball was reset, or the dominant mode moved elsewhere).
    pub(crate) fn reset(&mut self) {
        *self = Self::default();
    }

    /// The covariance grows by `q` m² in each axis (random walk, roughening):
    /// I ← (I⁻¹ + q·1)⁻¹ = I·(1 + q·I)⁻¹, defined for a singular I too.
    pub(crate) fn predict(&mut self, q: f64) {
        if q <= 0.0 || self.anchor.is_none() {
            return;
        }
        let grow = Matrix2::identity() + self.info * q;
        if let Some(inv) = grow.try_inverse() {
            let i = self.info * inv;
            self.info = 0.5 * (i + i.transpose());
        }
    }

    /// Adds the relations of one frame at the dominant mode `at`. A mode more than
    /// `radius` from the last one is another place: its information starts afresh.
    pub(crate) fn update<'r>(
        &mut self,
        relations: impl IntoIterator<Item = &'r Relation>,
        at: Vec2,
        radius: f64,
    ) {
        if self.anchor.is_some_and(|a| (a - at).norm() > radius) {
            self.reset();
        }
        self.anchor = Some(at);
        for r in relations {
            self.info += curvature(r, at);
            let z2 = r.z2(at);
            let z2 = if z2.is_finite() {
                z2.min(OUTLIER_Z2)
            } else {
                OUTLIER_Z2
            };
            self.z2_sum = RESIDUAL_MEMORY * self.z2_sum + z2;
            self.count = RESIDUAL_MEMORY * self.count + 1.0;
        }
    }

    /// Mean z² of the recent relations at the mode, at least 1.
    pub(crate) fn birge_ratio(&self) -> f64 {
        if self.count <= 0.0 {
            return 1.0;
        }
        (self.z2_sum / self.count).max(1.0)
    }

    /// The covariance at the mode, once the relations pin it in every direction.
    pub(crate) fn covariance(&self) -> Option<Matrix2<f64>> {
        self.anchor?;
        let e = self.info.symmetric_eigenvalues();
        if e.min().is_nan() || e.min() < MIN_INFORMATION || !e.max().is_finite() {
            return None;
        }
        self.info.try_inverse().map(|c| c * self.birge_ratio())
    }
}

/// Curvature (Hessian of ½z²) of one relation's cost at `p`, by central differences,
/// with negative eigenvalues dropped (a hypothesis inside a circle's radius curves the
/// cost the other way along the circle; that is no information). A relation that
/// rejects `p` as an outlier (flat robust cost) gives none.
fn curvature(r: &Relation, p: Vec2) -> Matrix2<f64> {
    let f = |dx: f64, dy: f64| 0.5 * r.z2(p + Vec2::new(dx, dy));
    let f0 = f(0.0, 0.0);
    if f0.is_nan() || 2.0 * f0 >= OUTLIER_Z2 {
        return Matrix2::zeros();
    }
    let h = STEP_M;
    let (fxp, fxm, fyp, fym) = (f(h, 0.0), f(-h, 0.0), f(0.0, h), f(0.0, -h));
    let (fpp, fpm, fmp, fmm) = (f(h, h), f(h, -h), f(-h, h), f(-h, -h));
    let values = [fxp, fxm, fyp, fym, fpp, fpm, fmp, fmm];
    if values.iter().any(|v| !v.is_finite()) {
        return Matrix2::zeros();
    }
    let hxx = (fxp - 2.0 * f0 + fxm) / (h * h);
    let hyy = (fyp - 2.0 * f0 + fym) / (h * h);
    let hxy = (fpp - fpm - fmp + fmm) / (4.0 * h * h);
    let eig = Matrix2::new(hxx, hxy, hxy, hyy).symmetric_eigen();
    let mut out = Matrix2::zeros();
    for k in 0..2 {
        let l = eig.eigenvalues[k];
        if l > 0.0 {
            let v = eig.eigenvectors.column(k);
            out += l * v * v.transpose();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ball::relations::{Locus, SigmaGrowth};

    fn circle(cx: f64, cy: f64, radius: f64, sigma: f64) -> Relation {
        Relation {
            locus: Locus::Circle {
                centre: Vec2::new(cx, cy),
                radius,
                growth: SigmaGrowth::constant(sigma),
                viewpoint: None,
            },
            sigma,
        }
    }

    /// Two circles crossing at right angles at the origin: σ in each direction is the
    /// circle's σ over √frames, the variance of independent frames averaged.
    #[test]
    fn crossing_circles_give_their_sigma_over_root_frames() {
        let rs = [circle(-2.0, 0.0, 2.0, 0.2), circle(0.0, -2.0, 2.0, 0.1)];
        let mut m = ModeInformation::default();
        for _ in 0..25 {
            m.update(&rs, Vec2::zeros(), 0.3);
        }
        let c = m.covariance().expect("pinned");
        assert!((c[(0, 0)].sqrt() - 0.2 / 5.0).abs() < 1e-3, "{c}");
        assert!((c[(1, 1)].sqrt() - 0.1 / 5.0).abs() < 1e-3, "{c}");
        assert!(c[(0, 1)].abs() < 1e-6);
    }

    /// Two circles that meet at a shallow angle leave the mode long along them, and
    /// the random walk between frames keeps the covariance from shrinking to nothing.
    #[test]
    fn a_shallow_crossing_is_long_along_the_loci_and_process_noise_widens() {
        // Centres nearly on one line through the crossing: both circles run near y.
        let rs = [circle(-2.0, 0.2, 2.01, 0.1), circle(2.0, 0.2, 2.01, 0.1)];
        let mut m = ModeInformation::default();
        for _ in 0..30 {
            m.update(&rs, Vec2::zeros(), 0.3);
        }
        let c = m.covariance().expect("pinned");
        assert!(c[(1, 1)] > 20.0 * c[(0, 0)], "{c}");
        let mut walked = ModeInformation::default();
        for _ in 0..300 {
            walked.predict(1e-4);
            walked.update(&rs[..1], Vec2::zeros(), 0.3);
            walked.update(&rs[1..], Vec2::zeros(), 0.3);
        }
        let w = walked.covariance().expect("pinned");
        assert!(w[(0, 0)] > 2.0 * c[(0, 0)], "{w} vs {c}");
        // Relations that disagree at the mode widen it by their mean z².
        let mut off = ModeInformation::default();
        for _ in 0..30 {
            off.update(&rs, Vec2::new(0.2, 0.0), 0.3);
        }
        let o = off.covariance().expect("pinned");
        assert!(
            off.birge_ratio() > 2.0 && o[(0, 0)] > 2.0 * c[(0, 0)],
            "{o}"
        );
        // A mode far away starts afresh: one circle alone pins nothing.
        walked.update(&rs[..1], Vec2::new(1.0, 1.0), 0.3);
        assert!(walked.covariance().is_none());
    }
}
