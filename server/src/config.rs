//! Server configuration (TOML): fields to create at start, sensor model, limits.

use crate::auth::AuthConfig;
use crate::ball::batch_fix::BatchFixParams;
use crate::ball::fusion::BallFusionMode;
use crate::ball::model::BallModelParams;
use crate::localizer::border_kalman::BorderKalmanParams;
use crate::localizer::mcl::MclParams;
use crate::localizer::motion::MotionNoise;
use crate::tls::TlsConfig;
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
    /// Most robots on all fields together (RegisterRobot past it: RESOURCE_EXHAUSTED).
    pub max_robots: usize,
    /// Most WatchWorld streams open at once (past it: RESOURCE_EXHAUSTED).
    pub max_watchers: usize,
    /// Most StreamFrames streams open at once (past it: RESOURCE_EXHAUSTED).
    pub max_frame_streams: usize,
    /// Most TCP connections open at once; one more is accepted and closed at once.
    pub max_connections: usize,
    /// Most concurrent HTTP/2 streams (calls) on one connection.
    pub max_streams_per_connection: u32,
    /// A connection whose peer sends nothing this long after connecting is closed, s.
    pub handshake_timeout_s: f64,
    /// A connection whose peer sends nothing for this long is closed, s. Live clients
    /// answer the keepalive pings, so keep it above `http2_keepalive_interval_s`.
    pub idle_timeout_s: f64,
    /// The server pings each connection this often, s.
    pub http2_keepalive_interval_s: f64,
    /// A connection that does not answer a ping within this is closed, s.
    pub http2_keepalive_timeout_s: f64,
    /// Sustained RPC calls per second per configured token, or per peer address for
    /// calls without one (past it: RESOURCE_EXHAUSTED); messages on an open stream
    /// are not counted.
    pub requests_per_s_per_peer: f64,
    /// Calls one token (or peer) may make at once above the sustained rate.
    pub request_burst_per_peer: u32,
    /// Frames of one field waiting to be applied; a frame past it is answered at once
    /// with RESOURCE_EXHAUSTED (a strict stream ends, a lenient one gets a rejected
    /// Estimate) instead of waiting behind an ever longer queue.
    pub frame_queue_per_field: usize,
    /// Threads that run the filters, apart from the gRPC I/O threads (0: one per core).
    pub compute_threads: usize,
    /// Niceness of the compute threads (0–19; Linux), so I/O and health checks win the
    /// cores when the filters are saturated.
    pub compute_nice: i32,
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
            max_robots: 4096,
            max_watchers: 256,
            max_frame_streams: 4096,
            max_connections: 1024,
            max_streams_per_connection: 256,
            handshake_timeout_s: 10.0,
            idle_timeout_s: 120.0,
            http2_keepalive_interval_s: 30.0,
            http2_keepalive_timeout_s: 20.0,
            requests_per_s_per_peer: 2000.0,
            request_burst_per_peer: 4000,
            frame_queue_per_field: 64,
            compute_threads: 0,
            compute_nice: 5,
        }
    }
}

impl Limits {
    pub fn shutdown_grace(&self) -> Duration {
        Duration::from_secs_f64(self.shutdown_grace_s)
    }
    pub fn handshake_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.handshake_timeout_s)
    }
    pub fn idle_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.idle_timeout_s)
    }
    pub fn http2_keepalive_interval(&self) -> Duration {
        Duration::from_secs_f64(self.http2_keepalive_interval_s)
    }
    pub fn http2_keepalive_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.http2_keepalive_timeout_s)
    }

    /// The connection and rate limits: all positive, durations within a day.
    fn validate_connections(&self) -> Result<(), String> {
        if self.max_robots == 0
            || self.max_watchers == 0
            || self.max_frame_streams == 0
            || self.max_connections == 0
            || self.max_streams_per_connection == 0
            || self.request_burst_per_peer == 0
        {
            return Err(
                "limits: max_robots, max_watchers, max_frame_streams, max_connections, \
                 max_streams_per_connection and request_burst_per_peer must be > 0"
                    .into(),
            );
        }
        for (name, v) in [
            ("handshake_timeout_s", self.handshake_timeout_s),
            ("idle_timeout_s", self.idle_timeout_s),
            (
                "http2_keepalive_interval_s",
                self.http2_keepalive_interval_s,
            ),
            ("http2_keepalive_timeout_s", self.http2_keepalive_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
                return Err(format!("limits.{name} must be in (0, 86400]"));
            }
        }
        if !(self.requests_per_s_per_peer.is_finite() && self.requests_per_s_per_peer > 0.0) {
            return Err("limits.requests_per_s_per_peer must be > 0".into());
        }
        if self.frame_queue_per_field == 0 {
            return Err("limits.frame_queue_per_field must be > 0".into());
        }
        if !(0..=19).contains(&self.compute_nice) {
            return Err("limits.compute_nice must be in [0, 19]".into());
        }
        Ok(())
    }
}

/// `[store]`: where the server keeps what a restart must not lose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StoreConfig {
    /// Directory of the embedded store (`locus.redb` inside). Empty: not set, so the
    /// library keeps everything in memory and the `locus-server` binary uses
    /// `./locus-data`; `none`: in memory. `--data-dir` overrides it.
    pub data_dir: String,
    /// Seconds between snapshots (one more at graceful shutdown): what SIGKILL can lose.
    pub snapshot_interval_s: f64,
    /// How fast a restored robot's position σ grows per second it was down, m/s.
    pub pose_sigma_growth_m_per_s: f64,
    /// How fast a restored robot's heading σ grows per second it was down, rad/s.
    pub heading_sigma_growth_rad_per_s: f64,
}

impl Default for StoreConfig {
    fn default() -> Self {
        Self {
            data_dir: String::new(),
            snapshot_interval_s: 2.0,
            pose_sigma_growth_m_per_s: 0.1,
            heading_sigma_growth_rad_per_s: 0.1,
        }
    }
}

impl StoreConfig {
    /// The store directory, or `None` for in-memory (empty or `none`).
    pub fn dir(&self) -> Option<std::path::PathBuf> {
        match self.data_dir.as_str() {
            "" | "none" => None,
            d => Some(d.into()),
        }
    }

    pub fn snapshot_interval(&self) -> Duration {
        Duration::from_secs_f64(self.snapshot_interval_s)
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.snapshot_interval_s.is_finite()
            && (0.05..=3600.0).contains(&self.snapshot_interval_s))
        {
            return Err("store.snapshot_interval_s must be in [0.05, 3600]".into());
        }
        for (name, v) in [
            ("pose_sigma_growth_m_per_s", self.pose_sigma_growth_m_per_s),
            (
                "heading_sigma_growth_rad_per_s",
                self.heading_sigma_growth_rad_per_s,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("store.{name} must be a finite number >= 0"));
            }
        }
        Ok(())
    }
}

/// The HTTP side's live monitor feed; where it listens is the binary's `--http` flag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpSettings {
    /// World states per second on each monitor feed, Hz (at most limits.max_watch_rate_hz).
    pub feed_rate_hz: f64,
    /// Ball and pose particles per filter in each feed state (at most limits.max_particle_sample).
    pub feed_particles: u32,
    /// On shutdown, `/readyz` (and gRPC health) report not serving for this long, s,
    /// while everything still serves, so a load balancer stops sending first; then
    /// streams end. 0: end at once. At most 60.
    pub shutdown_drain_s: f64,
}

impl Default for HttpSettings {
    fn default() -> Self {
        Self {
            feed_rate_hz: 20.0,
            feed_particles: 100,
            shutdown_drain_s: 0.0,
        }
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
    /// The batch fix that refines the ball's modes over a window of images.
    pub ball_fix: BatchFixParams,
    pub mcl: MclParams,
    pub border_kalman: BorderKalmanParams,
    pub http: HttpSettings,
    /// Base seed of every filter's random generator (mixed with field and robot ids),
    /// so a run with the same frames gives the same estimates.
    pub seed: u64,
    pub store: StoreConfig,
    pub record: RecordConfig,
    pub fields: Vec<FieldConfig>,
    /// Bearer tokens with roles; none: open (loopback only unless allowed).
    pub auth: AuthConfig,
    /// Certificate and key for TLS, and a CA for client certificates (mTLS).
    pub tls: TlsConfig,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            limits: Limits::default(),
            sensor_model: SensorModel::default(),
            motion_noise: MotionNoise::default(),
            ball_model: BallModelParams::default(),
            ball_fix: BatchFixParams::default(),
            mcl: MclParams::default(),
            border_kalman: BorderKalmanParams::default(),
            http: HttpSettings::default(),
            seed: 0x10C05,
            store: StoreConfig::default(),
            record: RecordConfig::default(),
            fields: default_fields(),
            auth: AuthConfig::default(),
            tls: TlsConfig::default(),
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
        l.validate_connections()?;
        let h = &self.http;
        if !(h.feed_rate_hz.is_finite()
            && h.feed_rate_hz > 0.0
            && h.feed_rate_hz <= l.max_watch_rate_hz)
        {
            return Err("http.feed_rate_hz must be in (0, limits.max_watch_rate_hz]".into());
        }
        if !(h.shutdown_drain_s.is_finite() && (0.0..=60.0).contains(&h.shutdown_drain_s)) {
            return Err("http.shutdown_drain_s must be in [0, 60]".into());
        }
        if h.feed_particles > l.max_particle_sample {
            return Err("http.feed_particles must be at most limits.max_particle_sample".into());
        }
        self.sensor_model.validate()?;
        self.motion_noise.validate()?;
        self.ball_model.validate()?;
        self.ball_fix.validate()?;
        self.mcl.validate()?;
        self.border_kalman.validate()?;
        self.store.validate()?;
        self.record.validate(l)?;
        let mut seen = HashSet::new();
        for f in &self.fields {
            check_id("fields.id", &f.id).map_err(|e| format!("{}: {}", e.field, e.reason))?;
            if !seen.insert(f.id.as_str()) {
                return Err(format!("fields: duplicate id '{}'", f.id));
            }
            f.resolve_map()?;
        }
        self.auth.validate()?;
        self.tls.validate()?;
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
        let e = ServerConfig::from_toml("[http]\nfeed_rate_hz = 0\n").unwrap_err();
        assert!(e.contains("http.feed_rate_hz"), "{e}");
        let e = ServerConfig::from_toml("[record]\nworld_rate_hz = 1000.0\n").unwrap_err();
        assert!(e.contains("record.world_rate_hz"), "{e}");
        let e = ServerConfig::from_toml("[record]\nqueue = 0\n").unwrap_err();
        assert!(e.contains("record.queue"), "{e}");
        let e = ServerConfig::from_toml("bogus = 1\n").unwrap_err();
        assert!(e.contains("bogus"), "{e}");
    }
}
