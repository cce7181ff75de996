//! What a field session takes from the server configuration.

use crate::ball::batch_fix::BatchFixParams;
use crate::ball::model::BallModelParams;
use crate::config::ServerConfig;
use crate::localizer::LocalizerSettings;
use locus_field::sensor_model::SensorModel;

/// Settings a session takes from the server configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SessionSettings {
    pub sensor_model: SensorModel,
    pub ball_model: BallModelParams,
    pub ball_fix: BatchFixParams,
    pub localizers: LocalizerSettings,
    /// Seeds every random generator of the session (with the field and robot ids).
    pub seed: u64,
    pub max_robots: usize,
    pub max_percepts_per_frame: usize,
}

/// A stable 64-bit seed from a base seed and a name (FNV-1a), so every field's and
/// robot's random generator is reproducible from the server seed and its id.
pub(crate) fn seed_for(base: u64, name: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64 ^ base;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl SessionSettings {
    /// The settings of a field: the filter sections of the configuration, its limits,
    /// and a seed of the field's own, from `seed_id` (the field's id, or the recorded
    /// field's id for a replay).
    pub fn for_field(config: &ServerConfig, seed_id: &str) -> Self {
        Self {
            sensor_model: config.sensor_model,
            ball_model: config.ball_model,
            ball_fix: config.ball_fix,
            localizers: LocalizerSettings {
                motion_noise: config.motion_noise,
                mcl: config.mcl,
                border_kalman: config.border_kalman,
            },
            seed: seed_for(config.seed, seed_id),
            max_robots: config.limits.max_robots_per_field,
            max_percepts_per_frame: config.limits.max_percepts_per_frame,
        }
    }
}
