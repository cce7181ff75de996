//! Locus: a localization server for robot teams.
//!
//! The domain core (everything but `service` and `server`) is plain Rust without gRPC
//! types: field maps, percepts, sensor models, localizers and field sessions.
//! `service` converts between protobuf messages and domain types; `server` runs it.

pub mod ball_model;
pub mod ball_track;
pub mod belief_merge;
pub mod config;
pub mod entropy;
pub mod error;
pub mod estimate;
pub mod field_map;
pub mod frame_validation;
pub mod geometry;
pub mod ids;
pub mod lane_math;
pub mod localizer;
pub mod params;
pub mod particle_summary;
pub mod percepts;
pub mod polyline;
pub mod presets;
pub mod registry;
pub mod relations;
pub mod resampling;
pub mod sensor_model;
pub mod server;
pub mod service;
pub mod session;
pub mod telemetry;

pub use server::{run, shutdown_signal};
