//! Robots that come back by themselves: a frame stream that survives a server restart.
//!
//! On a lost connection or stream, a [`ReconnectingRobot`] waits (exponential backoff
//! with jitter), reopens its stream on the same client (tonic's channel reconnects,
//! with the TLS settings of the `ConnectOptions` the client was made with, and the
//! client sends the same token), and — when the server answers NOT_FOUND because it
//! forgot the robot or its field (an in-memory restart) — registers the robot again
//! (and recreates the field where the caller owns it). The caller's sequence numbers
//! simply continue: a server that restored its store orders them against its last
//! snapshot, one that forgot the robot starts a new order. A RESOURCE_EXHAUSTED that
//! carries gRPC's retry pushback (`grpc-retry-pushback-ms`: a full frame queue, every
//! stream slot taken, a rate limit) is sent again after the pushback, like an outage;
//! refusals of the frame itself (INVALID_ARGUMENT, …) and limits without a pushback
//! are not retried.

use crate::{ClientError, FrameStream, LocusClient, RobotSpec, proto};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How long to wait between attempts, and when to give up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backoff {
    /// The first wait; each further attempt doubles it ...
    pub initial: Duration,
    /// ... up to this.
    pub max: Duration,
    /// An outage longer than this fails the robot for good.
    pub give_up_after: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(50),
            max: Duration::from_millis(500),
            give_up_after: Duration::from_secs(30),
        }
    }
}

impl Backoff {
    /// The wait before attempt `attempt` (0-based): the doubled delay, capped, times a
    /// uniform jitter in [0.5, 1) so that many robots do not retry in lockstep.
    pub fn delay(&self, attempt: u32, rng: &mut impl Rng) -> Duration {
        let doubled = self.initial.saturating_mul(1u32 << attempt.min(16));
        doubled.min(self.max).mul_f64(rng.random_range(0.5..1.0))
    }
}

/// A field the caller owns and may recreate after an in-memory server restart.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldRecipe {
    pub preset: String,
    pub fusion: proto::BallFusionMode,
}

/// What the reconnects cost, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReconnectStats {
    /// Outages survived (each may take several attempts).
    pub reconnects: u64,
    /// Times the robot had to be registered again.
    pub reregistrations: u64,
    /// Frames an overloaded server refused with a retry pushback, sent again.
    pub pushbacks: u64,
    /// The longest outage, s, and all outages together.
    pub max_downtime_s: f64,
    pub total_downtime_s: f64,
    /// When the last outage ended (first estimate after it), µs since the Unix epoch.
    pub last_recovered_unix_us: Option<u64>,
}

impl ReconnectStats {
    /// Adds another robot's: counts and downtime summed, the longest and latest kept.
    pub fn add(&mut self, other: &ReconnectStats) {
        self.reconnects += other.reconnects;
        self.reregistrations += other.reregistrations;
        self.pushbacks += other.pushbacks;
        self.total_downtime_s += other.total_downtime_s;
        self.max_downtime_s = self.max_downtime_s.max(other.max_downtime_s);
        self.last_recovered_unix_us = self
            .last_recovered_unix_us
            .max(other.last_recovered_unix_us);
    }
}

/// The shortest wait between two attempts (a pushback of 0 must not spin).
const MIN_WAIT: Duration = Duration::from_millis(1);

/// How a failed exchange goes on.
enum Failure {
    /// The connection or stream is gone: reconnect.
    Connection,
    /// The server does not know the robot or its field: register again.
    Unknown,
    /// The server is too busy for now and asks to retry after this long.
    Busy(Duration),
    /// The server refused the frame or the request: not retried.
    Refused,
}

/// The wait gRPC's retry pushback asks for, if the status carries one.
fn retry_pushback(s: &tonic::Status) -> Option<Duration> {
    let ms: u64 = s
        .metadata()
        .get(locus_proto::RETRY_PUSHBACK_HEADER)?
        .to_str()
        .ok()?
        .trim()
        .parse()
        .ok()?;
    Some(Duration::from_millis(ms))
}

fn classify(e: &ClientError) -> Failure {
    match e {
        ClientError::Status(s) => match s.code() {
            tonic::Code::NotFound => Failure::Unknown,
            tonic::Code::ResourceExhausted => match retry_pushback(s) {
                Some(after) => Failure::Busy(after),
                None => Failure::Refused,
            },
            tonic::Code::InvalidArgument
            | tonic::Code::FailedPrecondition
            | tonic::Code::PermissionDenied
            | tonic::Code::Unauthenticated
            | tonic::Code::AlreadyExists
            | tonic::Code::OutOfRange
            | tonic::Code::Unimplemented => Failure::Refused,
            _ => Failure::Connection,
        },
        ClientError::Url { .. } | ClientError::Tls(_) | ClientError::Invalid(_) => Failure::Refused,
        _ => Failure::Connection,
    }
}

/// A stale sequence after an outage: the server had applied the frame before the
/// connection broke (and kept it in its snapshot).
fn already_applied(e: &ClientError) -> bool {
    matches!(e, ClientError::Status(s)
        if s.code() == tonic::Code::InvalidArgument && s.message().starts_with("sequence"))
}

/// One robot's frame stream that reconnects by itself.
pub struct ReconnectingRobot {
    client: LocusClient,
    spec: RobotSpec,
    field: Option<FieldRecipe>,
    backoff: Backoff,
    stream: Option<FrameStream>,
    rng: SmallRng,
    pub stats: ReconnectStats,
}

impl ReconnectingRobot {
    /// A robot registered as `spec` (by the caller) on `client`'s server; `field`, if
    /// given, recreates its field when the server lost it.
    pub fn new(
        client: LocusClient,
        spec: RobotSpec,
        field: Option<FieldRecipe>,
        backoff: Backoff,
    ) -> Self {
        let seed = spec.robot_id.bytes().fold(0x5eed_u64, |h, b| {
            h.wrapping_mul(31).wrapping_add(u64::from(b))
        }) ^ u64::from(std::process::id());
        Self {
            client,
            spec,
            field,
            backoff,
            stream: None,
            rng: SmallRng::seed_from_u64(seed),
            stats: ReconnectStats::default(),
        }
    }

    async fn try_exchange(&mut self, frame: &proto::Frame) -> Result<proto::Estimate, ClientError> {
        if self.stream.is_none() {
            self.stream = Some(
                self.client
                    .open_frame_stream_for(&self.spec.field_id)
                    .await?,
            );
        }
        let stream = self.stream.as_mut().ok_or(ClientError::StreamClosed)?;
        stream.exchange(frame.clone()).await
    }

    /// Registers the robot again (and recreates its field if the caller owns it);
    /// what exists already is fine.
    async fn ensure_registered(&mut self) -> Result<(), ClientError> {
        let exists = |r: Result<(), ClientError>| match r {
            Err(ClientError::Status(s)) if s.code() == tonic::Code::AlreadyExists => Ok(()),
            other => other,
        };
        if let Some(f) = &self.field {
            let r = self
                .client
                .create_field(&self.spec.field_id, &f.preset, f.fusion)
                .await
                .map(|_| ());
            exists(r)?;
        }
        // Counted only when the server really had forgotten the robot.
        let r = self.client.register_robot(&self.spec).await.map(|_| ());
        if r.is_ok() {
            self.stats.reregistrations += 1;
        }
        exists(r)
    }

    /// Sends `frame` and waits for its estimate, riding out outages: `Ok(None)` when
    /// the server had applied the frame before the connection broke. Fails when the
    /// server refuses the frame, or when an outage (or overload) lasts longer than
    /// `give_up_after`.
    pub async fn exchange(
        &mut self,
        frame: proto::Frame,
    ) -> Result<Option<proto::Estimate>, ClientError> {
        // Since when the connection has been lost (a reconnect when it ends), and since
        // when the frame has been failing at all (the give-up clock).
        let mut outage: Option<Instant> = None;
        let mut failing: Option<Instant> = None;
        let mut attempt = 0u32;
        // Registering again is tried at once the first time; a NOT_FOUND after that
        // (the frame names another robot than the spec, say) waits like an outage.
        let mut registered_again = false;
        loop {
            let err = match self.try_exchange(&frame).await {
                Ok(e) => {
                    self.recovered(outage);
                    return Ok(Some(e));
                }
                Err(e) => e,
            };
            self.stream = None;
            if outage.is_some() && already_applied(&err) {
                self.recovered(outage);
                return Ok(None);
            }
            let mut wait = self.backoff.delay(attempt, &mut self.rng);
            let mut failure = classify(&err);
            if matches!(failure, Failure::Unknown) {
                match self.ensure_registered().await {
                    Ok(()) if !registered_again => {
                        registered_again = true;
                        continue;
                    }
                    Ok(()) => {}
                    // Refused, or the field is gone and not ours to recreate: final.
                    Err(e) if matches!(classify(&e), Failure::Refused | Failure::Unknown) => {
                        return Err(e);
                    }
                    Err(e) => failure = classify(&e),
                }
            }
            match failure {
                Failure::Refused => return Err(err),
                Failure::Busy(after) => {
                    self.stats.pushbacks += 1;
                    wait = after.mul_f64(self.rng.random_range(1.0..1.5));
                }
                Failure::Unknown => {}
                Failure::Connection => {
                    outage.get_or_insert_with(Instant::now);
                }
            }
            let since = *failing.get_or_insert_with(Instant::now);
            let left = self.backoff.give_up_after.saturating_sub(since.elapsed());
            if left.is_zero() {
                return Err(err);
            }
            // Never past the give-up time, and never a busy loop.
            tokio::time::sleep(wait.clamp(MIN_WAIT, left.max(MIN_WAIT))).await;
            attempt += 1;
        }
    }

    fn recovered(&mut self, outage: Option<Instant>) {
        let Some(since) = outage else { return };
        let down = since.elapsed().as_secs_f64();
        self.stats.reconnects += 1;
        self.stats.total_downtime_s += down;
        self.stats.max_downtime_s = self.stats.max_downtime_s.max(down);
        self.stats.last_recovered_unix_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .ok()
            .map(|d| d.as_micros() as u64);
    }

    /// Ends the stream.
    pub fn finish(&mut self) {
        if let Some(s) = &mut self.stream {
            s.finish();
        }
        self.stream = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_the_cap_with_jitter() {
        let b = Backoff::default();
        let mut rng = SmallRng::seed_from_u64(1);
        for attempt in 0..20 {
            let full = b.initial.saturating_mul(1 << attempt.min(16)).min(b.max);
            for _ in 0..50 {
                let d = b.delay(attempt, &mut rng);
                assert!(
                    d >= full / 2 && d < full,
                    "attempt {attempt}: {d:?} vs {full:?}"
                );
            }
        }
    }

    #[test]
    fn refusals_are_not_retried_and_unknown_robots_are_registered_again() {
        let s = |code| ClientError::Status(tonic::Status::new(code, "x"));
        assert!(matches!(
            classify(&s(tonic::Code::InvalidArgument)),
            Failure::Refused
        ));
        assert!(matches!(
            classify(&s(tonic::Code::NotFound)),
            Failure::Unknown
        ));
        assert!(matches!(
            classify(&s(tonic::Code::Unavailable)),
            Failure::Connection
        ));
        assert!(matches!(
            classify(&ClientError::StreamClosed),
            Failure::Connection
        ));
        // A full queue asks to come back later; a limit without a pushback is final.
        let mut busy = tonic::Status::resource_exhausted("queue full");
        busy.metadata_mut()
            .insert(locus_proto::RETRY_PUSHBACK_HEADER, "20".parse().unwrap());
        assert!(matches!(
            classify(&ClientError::Status(busy)),
            Failure::Busy(d) if d == Duration::from_millis(20)
        ));
        assert!(matches!(
            classify(&s(tonic::Code::ResourceExhausted)),
            Failure::Refused
        ));
        let stale = ClientError::Status(tonic::Status::invalid_argument(
            "sequence: 5 is not after the robot's last sequence 5",
        ));
        assert!(already_applied(&stale));
        assert!(!already_applied(&s(tonic::Code::InvalidArgument)));
    }
}
