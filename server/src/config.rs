//! Server configuration (TOML): fields to create at start, sensor model, limits.

use crate::ball::fusion::BallFusionMode;
use crate::ball::model::BallModelParams;
use crate::localizer::border_kalman::BorderKalmanParams;
use crate::localizer::mcl::MclParams;
use crate::localizer::motion::MotionNoise;
use locus_field::ids::check_id;
use locus_field::map::FieldMap;
use locus_field::presets::{self, FOUR_LEGGED_2005};
use locus_field::sensor_model::SensorModel;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::time::Duration;

/// Request limits that protect the server from oversized or abusive clients.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Most fields at once (CreateField past it: RESOURCE_EXHAUSTED).
    pub max_fields: usize,
    /// Most robots on one field (RegisterRobot past it: RESOURCE_EXHAUSTED).
    pub max_robots_per_field: usize,
    /// Most percepts in one frame (past it: INVALID_ARGUMENT).
    pub max_percepts_per_frame: usize,
    /// Highest WatchWorld rate, Hz.
    pub max_watch_rate_hz: f64,
    /// Most particles GetWorld/WatchWorld return per filter.
    pub max_particle_sample: u32,
    /// Longest wait for open streams to end on shutdown, s.
    pub shutdown_grace_s: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_fields: 1000,
            max_robots_per_field: 64,
            max_percepts_per_frame: 64,
            max_watch_rate_hz: 100.0,
            max_particle_sample: 10_000,
            shutdown_grace_s: 5.0,
        }
    }
}

impl Limits {
    pub fn shutdown_grace(&self) -> Duration {
        Duration::from_secs_f64(self.shutdown_grace_s)
    }
}

/// MCAP recording of everything the server applies (`--record DIR` sets `dir`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Directory the recordings go to; empty: no recording.
    pub dir: String,
    /// A new file starts once the current one holds about this many MB.
    pub max_file_mb: f64,
    /// ... or has been written for this long, s.
    pub max_file_s: f64,
    /// World snapshots per field and second (0: none).
    pub world_rate_hz: f64,
    /// Particles per filter in those snapshots.
    pub world_particles: u32,
    /// Events buffered for the file writer; past it events are dropped (counted and
    /// logged), so recording never slows the request path.
    pub queue: usize,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            dir: String::new(),
            max_file_mb: 256.0,
            max_file_s: 3600.0,
            world_rate_hz: 2.0,
            world_particles: 0,
            queue: 16384,
        }
    }
}

impl RecordConfig {
    pub fn validate(&self, limits: &Limits) -> Result<(), String> {
        if !(self.max_file_mb.is_finite() && self.max_file_mb > 0.0) {
            return Err("record.max_file_mb must be > 0".into());
        }
        if !(self.max_file_s.is_finite() && self.max_file_s > 0.0) {
            return Err("record.max_file_s must be > 0".into());
        }
        if !(self.world_rate_hz.is_finite()
            && (0.0..=limits.max_watch_rate_hz).contains(&self.world_rate_hz))
        {
            return Err("record.world_rate_hz must be in [0, limits.max_watch_rate_hz]".into());
        }
        if self.world_particles > limits.max_particle_sample {
            return Err("record.world_particles must be at most limits.max_particle_sample".into());
        }
        // The queue's slots are allocated when recording starts.
        if !(1..=1_000_000).contains(&self.queue) {
            return Err("record.queue must be in [1, 1000000]".into());
        }
        Ok(())
    }
}

/// A field to create at start: a preset or a full map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldConfig {
    pub id: String,
    #[serde(default)]
    pub preset: Option<String>,
    #[serde(default)]
    pub map: Option<FieldMap>,
    #[serde(default)]
    pub ball_fusion: BallFusionMode,
}

impl FieldConfig {
    /// The map this entry describes.
    pub fn resolve_map(&self) -> Result<FieldMap, String> {
        let at = format!("fields[id={}]", self.id);
        match (&self.preset, &self.map) {
            (Some(name), None) => presets::lookup(name).map_err(|e| format!("{at}.preset: {e}")),
            (None, Some(map)) => {
                map.validate().map_err(|e| format!("{at}.{e}"))?;
                Ok(map.clone())
            }
            _ => Err(format!("{at}: give exactly one of `preset` and `map`")),
        }
    }
}

fn default_fields() -> Vec<FieldConfig> {
    vec![FieldConfig {
        id: "default".to_string(),
        preset: Some(FOUR_LEGGED_2005.to_string()),
        map: None,
        ball_fusion: BallFusionMode::default(),
    }]
}

/// Everything `--config FILE` can set. A file without `[[fields]]` still gets the
/// built-in `default` field; `fields = []` starts with none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    pub limits: Limits,
    pub sensor_model: SensorModel,
    pub motion_noise: MotionNoise,
    pub ball_model: BallModelParams,
    pub mcl: MclParams,
    pub border_kalman: BorderKalmanParams,
    /// Base seed of every filter's random generator (mixed with field and robot ids),
    /// so a run with the same frames gives the same estimates.
    pub seed: u64,
    pub record: RecordConfig,
    pub fields: Vec<FieldConfig>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            limits: Limits::default(),
            sensor_model: SensorModel::default(),
            motion_noise: MotionNoise::default(),
            ball_model: BallModelParams::default(),
            mcl: MclParams::default(),
            border_kalman: BorderKalmanParams::default(),
            seed: 0x10C05,
            record: RecordConfig::default(),
            fields: default_fields(),
        }
    }
}

impl ServerConfig {
    /// Parses and validates a TOML document.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let config: ServerConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        config.validate()?;
        Ok(config)
    }

    /// Checks limits, sensor model and every field entry.
    pub fn validate(&self) -> Result<(), String> {
        let l = &self.limits;
        if l.max_fields == 0 || l.max_robots_per_field == 0 || l.max_percepts_per_frame == 0 {
            return Err(
                "limits: max_fields, max_robots_per_field and max_percepts_per_frame must be > 0"
                    .into(),
            );
        }
        if !(l.max_watch_rate_hz.is_finite() && l.max_watch_rate_hz > 0.0) {
            return Err("limits.max_watch_rate_hz must be > 0".into());
        }
        if !(l.shutdown_grace_s.is_finite() && (0.0..=3600.0).contains(&l.shutdown_grace_s)) {
            return Err("limits.shutdown_grace_s must be in [0, 3600]".into());
        }
        self.sensor_model.validate()?;
        self.motion_noise.validate()?;
        self.ball_model.validate()?;
        self.mcl.validate()?;
        self.border_kalman.validate()?;
        self.record.validate(l)?;
        let mut seen = HashSet::new();
        for f in &self.fields {
            check_id("fields.id", &f.id).map_err(|e| format!("{}: {}", e.field, e.reason))?;
            if !seen.insert(f.id.as_str()) {
                return Err(format!("fields: duplicate id '{}'", f.id));
            }
            f.resolve_map()?;
        }
        if self.fields.len() > l.max_fields {
            return Err("fields: more entries than limits.max_fields".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_serves_the_default_field() {
        let c = ServerConfig::default();
        assert_eq!(c.fields.len(), 1);
        assert_eq!(c.fields[0].id, "default");
        assert_eq!(
            c.fields[0].resolve_map().unwrap().preset.as_deref(),
            Some(FOUR_LEGGED_2005)
        );
        assert!(c.validate().is_ok());
        // An empty file is the default configuration.
        assert_eq!(ServerConfig::from_toml("").unwrap(), c);
    }

    #[test]
    fn file_with_fields_limits_and_sensor_overrides() {
        let c = ServerConfig::from_toml(
            r#"
            [limits]
            max_robots_per_field = 8
            [sensor_model.flag]
            reference_distance_m = 2.0
            distance_sigma_m = 0.3
            angle_sigma_rad = 0.02
            [[fields]]
            id = "walled"
            preset = "middle-size-2001"
            ball_fusion = "belief-merge"
            [[fields]]
            id = "lab"
            [fields.map]
            carpet = { x_min = -1.0, x_max = 1.0, y_min = -1.0, y_max = 1.0 }
            field_lines = { x_min = -1.0, x_max = 1.0, y_min = -1.0, y_max = 1.0 }
            ball_radius = 0.05
            "#,
        )
        .expect("valid config");
        assert_eq!(c.limits.max_robots_per_field, 8);
        assert_eq!(c.limits.max_fields, Limits::default().max_fields);
        assert_eq!(c.sensor_model.flag.distance_sigma_m, 0.3);
        assert_eq!(c.fields.len(), 2);
        assert_eq!(c.fields[0].ball_fusion, BallFusionMode::BeliefMerge);
    }

    #[test]
    fn bad_configs_say_what_is_wrong() {
        let e = ServerConfig::from_toml("[[fields]]\nid = \"x\"\npreset = \"nope\"\n").unwrap_err();
        assert!(e.contains("unknown preset 'nope'"), "{e}");
        let e = ServerConfig::from_toml("[limits]\nmax_fields = 0\n").unwrap_err();
        assert!(e.contains("max_fields"), "{e}");
        let e = ServerConfig::from_toml("[limits]\nshutdown_grace_s = 1e30\n").unwrap_err();
        assert!(e.contains("shutdown_grace_s"), "{e}");
        let e = ServerConfig::from_toml("[motion_noise]\ntranslation_per_m = -0.1\n").unwrap_err();
        assert!(e.contains("motion_noise.translation_per_m"), "{e}");
        let e = ServerConfig::from_toml("[record]\nworld_rate_hz = 1000.0\n").unwrap_err();
        assert!(e.contains("record.world_rate_hz"), "{e}");
        let e = ServerConfig::from_toml("[record]\nqueue = 0\n").unwrap_err();
        assert!(e.contains("record.queue"), "{e}");
        let e = ServerConfig::from_toml("bogus = 1\n").unwrap_err();
        assert!(e.contains("bogus"), "{e}");
    }
}
