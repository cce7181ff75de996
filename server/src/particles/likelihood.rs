//! The robust measurement likelihood every filter weighs its particles with.

/// Squared z-score at which a measurement counts as an outlier: beyond it the
/// likelihood stays flat (a Gaussian plus a uniform outlier floor), so one bad
/// percept cannot outweigh many good ones.
pub const OUTLIER_Z2: f64 = 16.0;

/// −log-likelihood contribution of a measurement error whose square in standard
/// deviations is `z2` (as `Relation::z2` gives it).
#[inline]
pub fn robust_cost_z2(z2: f64) -> f64 {
    0.5 * z2.min(OUTLIER_Z2)
}

/// `robust_cost_z2` in f32, for the f32 lanes of MCL's sensor update.
#[inline(always)]
pub fn robust_cost_z2_f32(z2: f32) -> f32 {
    0.5 * z2.min(OUTLIER_Z2 as f32)
}
