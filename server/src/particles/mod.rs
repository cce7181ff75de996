//! What the particle filters (ball model and MCL) share: resampling and reweighting,
//! the robust likelihood, summaries (modes, mean shift, covariance), entropy, and the
//! SIMD lane helpers the fast kernels are built from.

pub(crate) mod entropy;
pub(crate) mod kld;
pub(crate) mod lanes;
pub(crate) mod likelihood;
pub(crate) mod resampling;
pub(crate) mod summary;

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// One standard normal draw: the noise every particle filter adds.
#[inline]
pub(crate) fn gauss(rng: &mut impl Rng) -> f64 {
    StandardNormal.sample(rng)
}
