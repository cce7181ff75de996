//! What the particle filters (ball model and MCL) share: resampling and reweighting,
//! the robust likelihood, summaries (modes, mean shift, covariance), entropy, random
//! draws, update scratch, and the SIMD lane helpers the fast kernels are built from.

pub(crate) mod entropy;
pub(crate) mod kld;
pub(crate) mod lanes;
pub(crate) mod likelihood;
pub(crate) mod noise;
pub(crate) mod resampling;
pub(crate) mod scratch;
pub(crate) mod summary;
