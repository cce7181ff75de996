//! Locus: a localization server for robot teams.
//!
//! Rooms, each a folder with one door (`mod.rs`):
//! - `frame`: what one robot saw in one image, and the one place a frame is validated;
//! - `ball`: percept relations and their locus metric, the shared ball model and its
//!   track, the belief-merge baseline, and the fusion policy that picks between them;
//! - `localizer`: the odometry motion model, Monte-Carlo and border-line localization;
//! - `particles`: what the particle filters share (resampling, the robust likelihood,
//!   summaries and entropy, SIMD lane helpers);
//! - `session`: one field's story of a frame, and the registry of fields;
//! - `auth`: tokens (stored as hashes), roles and scopes, without gRPC types, shared
//!   by the gRPC interceptor and any HTTP layer;
//! - `service`: the only place with gRPC types (handlers, conversion, status codes);
//! - `store`: persistence of fields, robots and ball in an embedded redb file;
//! - `record`: MCAP recording of what the service applies, off the request path;
//! - `http`: the HTTP side (axum): the live monitor and its world feed, `/metrics`,
//!   `/healthz` and `/readyz`.
//!
//! `metrics` names every Prometheus metric and is what service and session record with.
//!
//! Geometry, maps, presets, ball motion, the observation and sensor models come from
//! `locus-field`. The public API is what the binary, the end-to-end tests (`config`,
//! `run`) and the benchmarks (`filters`) need; everything else is `pub(crate)`, so the
//! dead-code lint sees all of it.

pub mod auth;
pub(crate) mod ball;
pub mod config;
pub(crate) mod connections;
pub(crate) mod error;
pub(crate) mod estimate;
pub(crate) mod frame;
pub(crate) mod http;
pub(crate) mod localizer;
pub(crate) mod metrics;
pub(crate) mod particles;
pub(crate) mod rate_limit;
pub(crate) mod record;
pub(crate) mod refusals;
mod server;
pub(crate) mod service;
pub(crate) mod session;
pub(crate) mod store;
pub mod telemetry;
pub mod tls;

pub use server::{run, run_with_http, shutdown_signal};

/// The filters as the benchmarks (`benches/filters.rs`) time them: the ball model with
/// its relations, MCL and the border-line filter on validated frames.
pub mod filters {
    pub use crate::ball::batch_fix::{BallFix, BatchFixParams, FixImage, FixProblem, FixRobot};
    pub use crate::ball::model::{BallModel, BallModelParams, FrameRelations};
    pub use crate::ball::relations::{
        Locus, Relation, flag_ball_relation, goal_ball_relation, own_ball_relation,
    };
    pub use crate::estimate::{BallEstimate, BallMode};
    pub use crate::frame::{BallPercept, FlagPercept, Frame, GoalPercept, LineSegment};
    pub use crate::localizer::border_kalman::{BorderKalman, BorderKalmanParams, BorderUpdate};
    pub use crate::localizer::mcl::{Mcl, MclParams};
    pub use crate::localizer::motion::MotionNoise;
    pub use crate::localizer::{FrameContext, PoseBelief, SelfLocalizer};
}
