//! What every Locus crate knows about a field, written once: planar geometry and
//! angles, field maps and their presets, how a ball rolls, what a robot at a pose sees
//! (bearings, flag edges, distances, the camera's field of view) and the sensor model.
//!
//! The server's filters, the client's simulator and vision, the end-to-end tests and the
//! benchmarks all take these from here, so a truth in a test never comes from the code
//! it checks. No gRPC types: `locus-proto` converts maps to and from messages.

pub mod geometry;
pub mod ids;
pub mod map;
pub mod motion;
pub mod observation;
pub mod params;
pub mod presets;
pub mod sensor_model;

pub use geometry::{Odometry, Pose2, Rect, Vec2, normalize_angle};
pub use map::FieldMap;
