//! The server's Prometheus metrics: every name and label in one place, recorded where
//! the event happens (service, session) through the functions below, and rendered by
//! `http::metrics` for `/metrics`.
//!
//! The recorder (`metrics` + `metrics-exporter-prometheus`) is process-wide: servers
//! started in one process (as the end-to-end tests do) share the counters. The
//! current-state gauges `locus_fields` and `locus_robots` are not recorded here but
//! read from each server's own registry at scrape time (`http::metrics`).

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;
use std::time::Duration;

/// Frames applied or refused, by `field` and gRPC status `code` (`ok`, `invalid_argument`, …).
pub(crate) const FRAMES: &str = "locus_frames_total";
/// Server time to validate and apply one frame, by `field`, s.
pub(crate) const FRAME_LATENCY: &str = "locus_frame_latency_seconds";
/// Time of one filter update, by `filter` (`ball`, `mcl`, `border`), s.
pub(crate) const FILTER_UPDATE: &str = "locus_filter_update_seconds";
/// Frames waiting in a field's queue for the compute pool, by `field`.
pub(crate) const FRAME_QUEUE_DEPTH: &str = "locus_frame_queue_depth";
/// Frames refused at once (RESOURCE_EXHAUSTED) because their field's queue was full, by `field`.
pub(crate) const FRAMES_SHED: &str = "locus_frames_shed_total";
/// Compute passes over a field (each applies every frame that waited, with one ball fusion).
pub(crate) const FUSION_PASSES: &str = "locus_fusion_passes_total";
/// Open StreamFrames streams.
pub(crate) const OPEN_STREAMS: &str = "locus_open_streams";
/// Open world watchers, by `kind` (`grpc`: WatchWorld, `http`: monitor feeds).
pub(crate) const WATCHERS: &str = "locus_watchers";
/// Requests refused, by `reason` (`invalid_argument`, `invalid_frame`, `not_found`, …).
pub(crate) const REJECTED: &str = "locus_rejected_requests_total";
/// Fields of this server (rendered at scrape time).
pub(crate) const FIELDS: &str = "locus_fields";
/// Robots registered on a field, by `field` (rendered at scrape time).
pub(crate) const ROBOTS: &str = "locus_robots";

/// Histogram buckets, s: 10 µs to 1 s.
const BUCKETS_S: &[f64] = &[
    1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5,
    1.0,
];

/// The process-wide Prometheus recorder, installed on first use.
pub(crate) fn handle() -> &'static PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE.get_or_init(|| {
        let builder = PrometheusBuilder::new()
            .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), BUCKETS_S)
            .unwrap_or_else(|_| PrometheusBuilder::new());
        let recorder = builder.build_recorder();
        let handle = recorder.handle();
        if metrics::set_global_recorder(recorder).is_err() {
            tracing::warn!("another metrics recorder is installed; /metrics stays empty");
        }
        describe();
        handle
    })
}

fn describe() {
    metrics::describe_counter!(
        FRAMES,
        "Frames applied or refused, by field and status code"
    );
    metrics::describe_histogram!(
        FRAME_LATENCY,
        metrics::Unit::Seconds,
        "Server time to validate and apply one frame"
    );
    metrics::describe_histogram!(
        FILTER_UPDATE,
        metrics::Unit::Seconds,
        "Time of one filter update, by filter (ball, mcl, border)"
    );
    metrics::describe_gauge!(
        FRAME_QUEUE_DEPTH,
        "Frames waiting in a field's queue for the compute pool"
    );
    metrics::describe_counter!(
        FRAMES_SHED,
        "Frames refused with RESOURCE_EXHAUSTED because their field's queue was full"
    );
    metrics::describe_counter!(
        FUSION_PASSES,
        "Compute passes over a field (frames per pass = frames / passes)"
    );
    metrics::describe_gauge!(OPEN_STREAMS, "Open StreamFrames streams");
    metrics::describe_gauge!(
        WATCHERS,
        "Open world watchers (grpc: WatchWorld, http: monitor)"
    );
    metrics::describe_counter!(REJECTED, "Requests refused, by reason");
}

/// One frame's outcome: `code` is the gRPC code name (`ok` when applied). The field
/// label is the looked-up field's id, empty when the frame named no existing field
/// (so a client cannot grow the label set).
pub(crate) fn frame(field: &str, code: &'static str, elapsed: Duration) {
    metrics::counter!(FRAMES, "field" => field.to_string(), "code" => code).increment(1);
    metrics::histogram!(FRAME_LATENCY, "field" => field.to_string()).record(elapsed);
}

/// One filter update of `filter` (`ball`, `mcl`, `border`).
pub(crate) fn filter_update(filter: &'static str, elapsed: Duration) {
    metrics::histogram!(FILTER_UPDATE, "filter" => filter).record(elapsed);
}

/// The frames now waiting in `field`'s queue.
pub(crate) fn frame_queue_depth(field: &str, depth: usize) {
    metrics::gauge!(FRAME_QUEUE_DEPTH, "field" => field.to_string()).set(depth as f64);
}

/// A frame refused because `field`'s queue was full.
pub(crate) fn frame_shed(field: &str) {
    metrics::counter!(FRAMES_SHED, "field" => field.to_string()).increment(1);
}

/// One compute pass over a field's waiting frames.
pub(crate) fn fusion_pass() {
    metrics::counter!(FUSION_PASSES).increment(1);
}

/// A refused request.
pub(crate) fn rejected(reason: &'static str) {
    metrics::counter!(REJECTED, "reason" => reason).increment(1);
}

/// Counts one open stream or watcher while it lives.
pub(crate) struct OpenGauge(metrics::Gauge);

impl OpenGauge {
    /// A StreamFrames stream.
    pub(crate) fn stream() -> Self {
        Self::open(metrics::gauge!(OPEN_STREAMS))
    }

    /// A world watcher: `grpc` (WatchWorld) or `http` (monitor feed).
    pub(crate) fn watcher(kind: &'static str) -> Self {
        Self::open(metrics::gauge!(WATCHERS, "kind" => kind))
    }

    fn open(gauge: metrics::Gauge) -> Self {
        gauge.increment(1.0);
        Self(gauge)
    }
}

impl Drop for OpenGauge {
    fn drop(&mut self) {
        self.0.decrement(1.0);
    }
}
