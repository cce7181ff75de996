//! The one place where refused requests and connections are logged, so an operator
//! can see why a robot fails: each refusal once at `debug` (code, RPC, field, robot,
//! peer, and the status message as `detail`), and per cause (RPC and code) a count at `info` at most once per
//! second, so a flood of bad requests cannot flood the log.

use parking_lot::Mutex;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tonic::Status;
use tracing::{debug, info};

/// Shortest time between two `info` summaries of one cause.
const SUMMARY_PERIOD: Duration = Duration::from_secs(1);

/// Causes tracked one by one; past it new causes share `OTHER_CAUSES`, so causes
/// built from client input (a request path, an accept error) cannot grow the map.
const MAX_CAUSES: usize = 256;

/// The cause that counts refusals of every cause past `MAX_CAUSES`.
const OTHER_CAUSES: &str = "other causes";

#[derive(Default)]
struct Cause {
    /// Refusals since the last summary.
    unreported: u64,
    last_summary: Option<Instant>,
}

/// Counts refusals per cause; shared by the service, the rate limit and the accept
/// loop. Causes are RPC names × status codes and connection reasons; the map holds
/// at most `MAX_CAUSES` of them.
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
        self.request_refused_at(rpc, field, robot, peer, status, Instant::now());
    }

    /// As `request_refused`, at `now` (tests drive the clock).
    fn request_refused_at(
        &self,
        rpc: &str,
        field: &str,
        robot: &str,
        peer: Option<SocketAddr>,
        status: &Status,
        now: Instant,
    ) {
        let code = locus_proto::code_name(status.code());
        debug!(
            code,
            rpc,
            field_id = %locus_field::ids::clip(field),
            robot_id = %locus_field::ids::clip(robot),
            peer = ?peer,
            // Not `message`: that field is the event's own text ("request refused").
            detail = status.message(),
            "request refused"
        );
        self.count(format!("{rpc} {code}"), now);
    }

    /// A connection closed at once (over the cap) or an accept that failed.
    pub fn connection_refused(&self, peer: Option<SocketAddr>, reason: &str) {
        debug!(peer = ?peer, reason, "connection refused");
        self.count(format!("connection: {reason}"), Instant::now());
    }

    fn count(&self, cause: String, now: Instant) {
        let mut causes = self.causes.lock();
        let cause = if causes.len() >= MAX_CAUSES && !causes.contains_key(&cause) {
            OTHER_CAUSES.to_string()
        } else {
            cause
        };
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

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;
    use std::io::Write;
    use std::sync::Arc;

    /// A `MakeWriter` target: every log line lands in the shared buffer.
    #[derive(Clone, Default)]
    struct Captured(Arc<Mutex<Vec<u8>>>);

    impl Write for Captured {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Captured {
        /// The JSON lines logged so far.
        fn lines(&self) -> Vec<Value> {
            String::from_utf8(self.0.lock().clone())
                .expect("utf-8 logs")
                .lines()
                .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
                .collect()
        }
    }

    thread_local! {
        /// The buffer this thread's events go to while `capture` runs.
        static SINK: std::cell::RefCell<Option<Captured>> = const { std::cell::RefCell::new(None) };
    }

    /// The global test subscriber's writer: the calling thread's `SINK`, or nowhere.
    struct ThreadSink;

    impl Write for ThreadSink {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            SINK.with(|s| {
                if let Some(out) = s.borrow_mut().as_mut() {
                    out.write_all(buf)?;
                }
                Ok(buf.len())
            })
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// Runs `f` with every event this thread logs at `debug` and above written as JSON
    /// into the returned buffer. One global subscriber for the whole test binary: a
    /// scoped one per test (`with_default`) races with other test threads over
    /// tracing's global callsite interest and max level, and lost events.
    fn capture(f: impl FnOnce()) -> Vec<Value> {
        static INSTALL: std::sync::Once = std::sync::Once::new();
        INSTALL.call_once(|| {
            let subscriber = tracing_subscriber::fmt()
                .json()
                .with_max_level(tracing::Level::DEBUG)
                .with_writer(|| ThreadSink)
                .finish();
            // Another test may have installed one first; then events reach theirs.
            let _ = tracing::subscriber::set_global_default(subscriber);
        });
        let out = Captured::default();
        SINK.with(|s| *s.borrow_mut() = Some(out.clone()));
        f();
        SINK.with(|s| *s.borrow_mut() = None);
        out.lines()
    }

    fn at<'a>(lines: &'a [Value], level: &str, message: &str) -> Vec<&'a Value> {
        lines
            .iter()
            .filter(|l| l["level"] == level && l["fields"]["message"] == message)
            .collect()
    }

    const SUMMARY: &str =
        "refused (count since the last summary of this cause, at most one per second)";

    fn peer() -> Option<SocketAddr> {
        Some(SocketAddr::from(([192, 168, 1, 7], 40123)))
    }

    #[test]
    fn a_refusal_is_logged_once_at_debug_with_code_rpc_field_robot_and_peer() {
        let refusals = Refusals::default();
        let long_robot = "r".repeat(5000);
        let lines = capture(|| {
            refusals.request_refused(
                "PushFrame",
                "home",
                &long_robot,
                peer(),
                &Status::not_found("robot_id: robot 'rrr…' is not registered on this field"),
            );
        });
        let debug = at(&lines, "DEBUG", "request refused");
        assert_eq!(debug.len(), 1, "{lines:?}");
        let f = &debug[0]["fields"];
        assert_eq!(f["code"], "NOT_FOUND");
        assert_eq!(f["rpc"], "PushFrame");
        assert_eq!(f["field_id"], "home");
        assert_eq!(f["peer"], "Some(192.168.1.7:40123)");
        let robot = f["robot_id"].as_str().expect("robot_id");
        assert!(
            robot.starts_with("rrrr") && robot.chars().count() <= 65,
            "{robot}"
        );
        assert!(
            f["detail"]
                .as_str()
                .is_some_and(|m| m.contains("not registered")),
            "{f}"
        );
        // The first refusal of a cause is summarized at once.
        let info = at(&lines, "INFO", SUMMARY);
        assert_eq!(info.len(), 1, "{lines:?}");
        assert_eq!(info[0]["fields"]["cause"], "PushFrame NOT_FOUND");
        assert_eq!(info[0]["fields"]["count"], 1);
        assert_eq!(lines.len(), 2, "nothing else is logged: {lines:?}");
    }

    #[test]
    fn summaries_come_at_most_once_per_second_per_cause_and_count_every_refusal() {
        let refusals = Refusals::default();
        let t0 = Instant::now();
        let bad = Status::invalid_argument("ball.distance: NaN is not a finite number");
        let gone = Status::not_found("field_id: no field 'nowhere'");
        // 1000 refusals of one cause, 37 ms apart (37 s in all), and one of another
        // cause every 10th.
        let lines = capture(|| {
            for i in 0..1000u64 {
                let now = t0 + Duration::from_millis(37 * i);
                refusals.request_refused_at("PushFrame", "f", "r1", peer(), &bad, now);
                if i % 10 == 0 {
                    refusals.request_refused_at("GetWorld", "nowhere", "", peer(), &gone, now);
                }
            }
        });
        assert_eq!(at(&lines, "DEBUG", "request refused").len(), 1100);
        for (cause, total) in [
            ("PushFrame INVALID_ARGUMENT", 1000),
            ("GetWorld NOT_FOUND", 100),
        ] {
            let summaries: Vec<&Value> = at(&lines, "INFO", SUMMARY)
                .into_iter()
                .filter(|l| l["fields"]["cause"] == cause)
                .collect();
            // Refusals every 37 ms (or 370 ms) over 36.963 s: a summary at 0 s and then
            // at the first refusal at least 1 s after the previous summary.
            let period_ms = if total == 1000 { 37 } else { 370 };
            let mut expected = 0;
            let mut last: Option<u64> = None;
            for i in 0..total {
                let t = i * period_ms;
                if last.is_none_or(|l| t - l >= 1000) {
                    expected += 1;
                    last = Some(t);
                }
            }
            assert_eq!(summaries.len(), expected, "{cause}");
            assert!(
                summaries.len() <= 38,
                "{cause}: one a second at most over 37 s"
            );
            assert_eq!(summaries[0]["fields"]["count"], 1, "{cause}");
            let counted: u64 = summaries
                .iter()
                .map(|l| l["fields"]["count"].as_u64().expect("count"))
                .sum();
            let unreported = refusals.causes.lock()[cause].unreported;
            assert_eq!(
                counted + unreported,
                total,
                "{cause}: every refusal counted once"
            );
        }
    }

    #[test]
    fn connection_refusals_are_logged_and_summarized_too() {
        let refusals = Refusals::default();
        let lines = capture(|| {
            for _ in 0..3 {
                refusals.connection_refused(peer(), "1024 connections open, the limit");
            }
        });
        let debug = at(&lines, "DEBUG", "connection refused");
        assert_eq!(debug.len(), 3);
        assert_eq!(debug[0]["fields"]["peer"], "Some(192.168.1.7:40123)");
        assert_eq!(
            debug[0]["fields"]["reason"],
            "1024 connections open, the limit"
        );
        // All three within the same second (the test takes microseconds, and a second
        // summary could only come a full second after the first).
        let info = at(&lines, "INFO", SUMMARY);
        assert!(!info.is_empty() && info.len() <= 3, "{info:?}");
        assert_eq!(info[0]["fields"]["count"], 1);
    }

    #[test]
    fn causes_from_client_input_cannot_grow_the_map() {
        let refusals = Refusals::default();
        let status = Status::resource_exhausted("rate limit");
        let t0 = Instant::now();
        for i in 0..10_000 {
            let rpc = format!("/made/up/path/{i}");
            refusals.request_refused_at(&rpc, "", "", None, &status, t0);
        }
        let causes = refusals.causes.lock();
        assert!(causes.len() <= MAX_CAUSES + 1, "{}", causes.len());
        assert!(causes.contains_key(OTHER_CAUSES));
    }
}
