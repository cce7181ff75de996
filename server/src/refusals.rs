//! The one place where refused requests and connections are logged, so an operator
//! can see why a robot fails: each refusal once at `debug` (code, RPC, field, robot,
//! peer, message), and per cause (RPC and code) a count at `info` at most once per
//! second, so a flood of bad requests cannot flood the log.

use parking_lot::Mutex;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tonic::Status;
use tracing::{debug, info};

/// Shortest time between two `info` summaries of one cause.
const SUMMARY_PERIOD: Duration = Duration::from_secs(1);

#[derive(Default)]
struct Cause {
    /// Refusals since the last summary.
    unreported: u64,
    last_summary: Option<Instant>,
}

/// Counts refusals per cause; shared by the service, the rate limit and the accept
/// loop. Causes come from a fixed set (RPC names × status codes), so the map stays
/// small.
#[derive(Default)]
pub struct Refusals {
    causes: Mutex<HashMap<String, Cause>>,
}

impl Refusals {
    /// A request answered with `status`; `field` and `robot` may be empty.
    pub fn request_refused(
        &self,
        rpc: &str,
        field: &str,
        robot: &str,
        peer: Option<SocketAddr>,
        status: &Status,
    ) {
        let code = locus_proto::code_name(status.code());
        debug!(
            code,
            rpc,
            field_id = %locus_field::ids::clip(field),
            robot_id = %locus_field::ids::clip(robot),
            peer = ?peer,
            message = status.message(),
            "request refused"
        );
        self.count(format!("{rpc} {code}"));
    }

    /// A connection closed at once (over the cap) or an accept that failed.
    pub fn connection_refused(&self, peer: Option<SocketAddr>, reason: &str) {
        debug!(peer = ?peer, reason, "connection refused");
        self.count(format!("connection: {reason}"));
    }

    fn count(&self, cause: String) {
        let now = Instant::now();
        let mut causes = self.causes.lock();
        let entry = causes.entry(cause.clone()).or_default();
        entry.unreported += 1;
        if entry
            .last_summary
            .is_none_or(|t| now.duration_since(t) >= SUMMARY_PERIOD)
        {
            info!(
                cause = %cause,
                count = entry.unreported,
                "refused (count since the last summary of this cause, at most one per second)"
            );
            entry.unreported = 0;
            entry.last_summary = Some(now);
        }
    }
}
