//! The load generator: many robots, each with its own frame stream at a fixed rate,
//! against a server on this machine. Reports throughput and latency percentiles.
//!
//! It creates its own fields (`load-<run tag>-0`, `load-<run tag>-1`, …, the tag unique
//! to the run), deletes them afterwards — also on Ctrl-C, SIGTERM and failure — and
//! refuses any server address that is not loopback. Its robots reconnect by themselves
//! (`reconnect`): a server restart costs downtime, reported, not the run.

use crate::cleanup::{delete_fields_with_prefix, interrupted, run_tag};
use crate::frames::{Pose, ball_percept, flag_percept, odometry_between};
use crate::reconnect::{Backoff, FieldRecipe, ReconnectStats, ReconnectingRobot};
use crate::{ConnectOptions, LocusClient, RobotSpec, proto};
use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use std::net::IpAddr;
use std::time::{Duration, Instant};
use tokio::task::JoinSet;

/// What to run.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    /// The server (loopback only) and how to reach it: TLS, token, and how long to
    /// wait for each connection. Every connection of the run is made with it.
    pub connection: ConnectOptions,
    pub fields: usize,
    pub robots_per_field: usize,
    /// Frames per second per robot.
    pub rate_hz: f64,
    pub duration: Duration,
    /// HTTP/2 connections the robots' streams are spread over.
    pub connections: usize,
    /// Prefix of the field ids; the run's tag follows it.
    pub field_prefix: String,
    /// A robot whose server stays away longer than this fails for good.
    pub give_up_after: Duration,
    /// The server's process id, for its CPU time per frame; None: the process
    /// listening on the server's loopback port, when this user may see it.
    pub server_pid: Option<u32>,
    /// How long the bare Health/Check ceiling is measured before the load (zero: not).
    pub ceiling_duration: Duration,
    /// Beacon percepts in every frame (the visible beacons, repeated as needed): 2 as
    /// a robot sees them; up to the server's percept limit for a heavy client.
    pub percepts_per_frame: usize,
    /// When each robot's frames start within the period.
    pub clocks: RobotClocks,
    /// Seconds of load before `duration` whose frames are sent but reported apart: the
    /// streams opening and every filter's first frames (a lost robot's global
    /// localization), which are not the steady state a rate is held at.
    pub warmup: Duration,
}

/// When the robots' frame clocks tick relative to each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotClocks {
    /// Each robot's first frame at its own random phase within the period (seeded):
    /// robots with cameras of their own, which nothing synchronizes, as on a field.
    Independent { seed: u64 },
    /// Every robot's frame in the same instant, every period: the worst burst a
    /// server can be sent at this rate (the latency then includes draining it).
    Aligned,
}

/// Each of `robots` robots' delay before its first frame, within `period`.
pub fn first_frame_offsets(robots: usize, period: Duration, clocks: RobotClocks) -> Vec<Duration> {
    use rand::{Rng, SeedableRng};
    match clocks {
        RobotClocks::Aligned => vec![Duration::ZERO; robots],
        RobotClocks::Independent { seed } => {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            (0..robots)
                .map(|_| period.mul_f64(rng.random::<f64>()))
                .collect()
        }
    }
}

/// Beacon percepts per frame of a run unless told otherwise.
pub const DEFAULT_PERCEPTS_PER_FRAME: usize = 2;

/// What was measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LoadReport {
    pub robots: usize,
    /// Frames due in the measured window (after the warm-up) and answered, and the
    /// window's length.
    pub frames: u64,
    pub errors: u64,
    pub elapsed_s: f64,
    pub frames_per_s: f64,
    pub latency_p50_us: u64,
    pub latency_p90_us: u64,
    pub latency_p99_us: u64,
    pub latency_max_us: u64,
    /// The run's fields are `{field_prefix}0`, `{field_prefix}1`, …
    pub field_prefix: String,
    /// Outages the robots rode out (summed over robots), and re-registrations.
    pub reconnects: u64,
    pub reregistrations: u64,
    /// Frames the overloaded server refused with a retry pushback and that were sent
    /// again (their latency includes the wait).
    pub pushbacks: u64,
    /// The longest outage of any robot, s.
    pub max_downtime_s: f64,
    /// When the last robot came back after its last outage, µs since the Unix epoch.
    pub last_recovered_unix_us: Option<u64>,
    /// Robots that failed for good (refused, or their server stayed away), and the
    /// first one's robot and error.
    pub robots_failed: usize,
    pub first_failure: Option<String>,
    /// Bare `grpc.health.v1.Health/Check` calls per second at the same concurrency
    /// (one caller per robot, same connections), measured just before the load: the
    /// most this server and client can answer here. 0 when not measured.
    pub ceiling_per_s: f64,
    /// Delivered frames per second as a share of `ceiling_per_s` (0 when not measured).
    pub share_of_ceiling: f64,
    /// Health/Check calls of the ceiling measurement that failed (0 for a valid ceiling).
    pub ceiling_failures: u64,
    /// Server CPU time (user + system, from /proc/<pid>/stat) per delivered frame, µs;
    /// None when the server process is not known.
    pub server_cpu_us_per_frame: Option<f64>,
    pub server_pid: Option<u32>,
    /// Server resident memory before the run created its fields and at the end of the
    /// load (fields still there), KiB; None when the server process is not known.
    pub server_rss_before_kib: Option<u64>,
    pub server_rss_after_kib: Option<u64>,
    /// (after − before) / robots, KiB: what one robot with its share of a field costs.
    pub server_rss_per_robot_kib: Option<f64>,
    /// A health prober's view during the load: one `Health/Check` every
    /// `HEALTH_PROBE_PERIOD` on a connection of its own (as an orchestrator's probe
    /// would have), its latency percentiles in µs and the checks that failed.
    pub health_checks: u64,
    pub health_failures: u64,
    pub health_p50_us: u64,
    pub health_p99_us: u64,
    pub health_max_us: u64,
    /// How the robots' frame clocks were set against each other.
    pub clocks: RobotClocks,
    /// The warm-up before the measured window: its length, the frames answered in it
    /// and their latency p99 and max, µs (the streams' start-up cost).
    pub warmup_s: f64,
    pub warmup_frames: u64,
    pub warmup_latency_p99_us: u64,
    pub warmup_latency_max_us: u64,
}

/// How often the health prober checks during a load run.
pub const HEALTH_PROBE_PERIOD: Duration = Duration::from_millis(20);

/// What the health prober saw.
struct HealthProbe {
    latencies: Histogram<u64>,
    failures: u64,
}

/// One `Health/Check` every `HEALTH_PROBE_PERIOD` on `client` from `from` until
/// `deadline`: how responsive the server's I/O stays while its filters are busy.
async fn probe_health(client: LocusClient, from: Instant, deadline: Instant) -> HealthProbe {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_client::HealthClient;
    let mut health = HealthClient::new(client.channel());
    let mut probe = HealthProbe {
        latencies: new_histogram(),
        failures: 0,
    };
    let mut tick = tokio::time::interval_at(from.into(), HEALTH_PROBE_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while Instant::now() < deadline {
        tick.tick().await;
        let sent = Instant::now();
        match tokio::time::timeout(
            Duration::from_secs(5),
            health.check(HealthCheckRequest::default()),
        )
        .await
        {
            Ok(Ok(_)) => {
                let us = sent.elapsed().as_micros() as u64;
                // Values beyond the histogram's range count at its top.
                probe.latencies.saturating_record(us.max(1));
            }
            Ok(Err(status)) => {
                probe.failures += 1;
                tracing::debug!(code = ?status.code(), "health check failed: {}", status.message());
            }
            Err(_) => probe.failures += 1,
        }
    }
    probe
}

/// Accepts only loopback hosts (127.0.0.0/8, ::1, localhost).
pub fn check_loopback(url: &str) -> anyhow::Result<()> {
    let url = crate::normalize_url(url)?;
    let uri: tonic::transport::Uri = url.parse().context("parsing --server")?;
    let host = uri.host().unwrap_or("");
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let ok = host == "localhost" || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback());
    if !ok {
        bail!("the load generator only targets loopback (127.0.0.1, ::1, localhost), not '{host}'");
    }
    Ok(())
}

fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000, 3).expect("static histogram bounds are valid")
}

/// A robot walking a circle of radius 1 m around the centre, seeing the ball and
/// `percepts` beacon percepts: the beacons it can see in map order, from the first
/// again when there are more percepts than beacons (exact percepts).
fn frame_at(
    field_id: &str,
    robot_id: &str,
    sequence: u64,
    phase: f64,
    map: &proto::FieldMap,
    percepts: usize,
) -> (proto::Frame, Pose) {
    let t = phase + sequence as f64 * 0.01;
    let pose = Pose {
        x: t.cos(),
        y: t.sin(),
        theta: crate::frames::normalize_angle(t + std::f64::consts::FRAC_PI_2),
    };
    let prev_t = t - 0.01;
    let prev = Pose {
        x: prev_t.cos(),
        y: prev_t.sin(),
        theta: crate::frames::normalize_angle(prev_t + std::f64::consts::FRAC_PI_2),
    };
    let frame = proto::Frame {
        field_id: field_id.to_string(),
        robot_id: robot_id.to_string(),
        sequence,
        capture_time_us: sequence * 33_333,
        odometry: Some(odometry_between(&prev, &pose)),
        ball: Some(ball_percept(&pose, 0.3, 0.2)),
        // Lazily, so the usual 2 percepts cost two beacons; bounded, in case none is seen.
        flags: map
            .landmarks
            .iter()
            .cycle()
            .take(percepts * map.landmarks.len())
            .filter_map(|l| flag_percept(&pose, l))
            .take(percepts)
            .collect(),
        ..Default::default()
    };
    (frame, pose)
}

/// What one robot's run gave.
struct RobotOutcome {
    /// Latencies of the frames sent in the measured window, and in the warm-up.
    latencies: Histogram<u64>,
    warmup_latencies: Histogram<u64>,
    errors: u64,
    /// Why the robot failed for good, if it did.
    failure: Option<String>,
    stats: ReconnectStats,
}

/// What a robot's frames show: its field's map and how many beacon percepts.
struct FrameSource {
    map: proto::FieldMap,
    percepts: usize,
}

/// When a robot sends: every `period` from `first_frame`; frames sent from
/// `measure_from` on are measured; none after `deadline`.
#[derive(Clone, Copy)]
struct SendTimes {
    period: Duration,
    first_frame: Instant,
    measure_from: Instant,
    deadline: Instant,
}

async fn robot_loop(
    mut robot: ReconnectingRobot,
    field_id: String,
    robot_id: String,
    source: FrameSource,
    times: SendTimes,
    phase: f64,
) -> RobotOutcome {
    let SendTimes {
        period,
        first_frame,
        measure_from,
        deadline,
    } = times;
    let mut hist = new_histogram();
    let mut warmup_hist = new_histogram();
    let mut errors = 0;
    let mut failure = None;
    // Every frame at first_frame + k·period: a late answer skips the frames whose
    // times passed (they count as not delivered) instead of moving the robot's clock,
    // so clocks stay as `RobotClocks` set them, aligned ones too.
    let mut ticks = tokio::time::interval_at(first_frame.into(), period);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut sequence = 0;
    loop {
        // The frame's own time decides where it counts, not when the task ran.
        let due = ticks.tick().await.into_std();
        if due >= deadline {
            break;
        }
        sequence += 1;
        let (frame, _) = frame_at(
            &field_id,
            &robot_id,
            sequence,
            phase,
            &source.map,
            source.percepts,
        );
        let sent = Instant::now();
        match robot.exchange(frame).await {
            Ok(Some(_)) => {
                let us = sent.elapsed().as_micros().max(1) as u64;
                let h = if due < measure_from {
                    &mut warmup_hist
                } else {
                    &mut hist
                };
                let _ = h.record(us);
            }
            Ok(None) => {}
            Err(e) => {
                errors += 1;
                failure = Some(format!("{field_id}/{robot_id}: {e}"));
                break;
            }
        }
    }
    robot.finish();
    RobotOutcome {
        latencies: hist,
        warmup_latencies: warmup_hist,
        errors,
        failure,
        stats: robot.stats,
    }
}

/// Bare `Health/Check` calls per second with `callers` concurrent callers spread over
/// `clients`' connections, for the whole of `duration`: the ceiling a run's frames/s is
/// a share of; and how many calls failed (a refused call is not counted as an answer,
/// and the callers go on, so a limit cannot shorten the window and inflate the rate).
async fn health_ceiling(
    clients: &[LocusClient],
    callers: usize,
    duration: Duration,
) -> anyhow::Result<(f64, u64)> {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_client::HealthClient;
    let start = Instant::now();
    let deadline = start + duration;
    let mut tasks = JoinSet::new();
    for i in 0..callers {
        let mut health = HealthClient::new(clients[i % clients.len()].channel());
        tasks.spawn(async move {
            let (mut calls, mut failures) = (0u64, 0u64);
            while Instant::now() < deadline {
                if health.check(HealthCheckRequest::default()).await.is_ok() {
                    calls += 1;
                } else {
                    failures += 1;
                    // A refusing or broken connection: do not spin.
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
            }
            (calls, failures)
        });
    }
    let (mut calls, mut failures) = (0, 0);
    while let Some(n) = tasks.join_next().await {
        let (c, f) = n.context("health caller panicked")?;
        calls += c;
        failures += f;
    }
    Ok((calls as f64 / start.elapsed().as_secs_f64(), failures))
}

/// What `run_max` found.
#[derive(Debug, Clone)]
pub struct MaxSearch {
    /// Every run, (rate per robot, report), in order.
    pub runs: Vec<(f64, LoadReport)>,
    /// The highest rate held, if any.
    pub best: Option<f64>,
}

impl MaxSearch {
    /// The run whose robots failed for good, if one did: it ended the search, so it
    /// is the last.
    pub fn failed_run(&self) -> Option<&(f64, LoadReport)> {
        self.runs.last().filter(|(_, r)| r.robots_failed > 0)
    }
}

/// `--max`: the highest per-robot rate whose run holds p99 ≤ `p99_limit` with every
/// offered frame delivered (≥ 95 %). Doubles the rate from `cfg.rate_hz` until a run
/// misses, then bisects `steps` times. A run whose robots failed for good (the server
/// went away or refused them) ends the search (`failed_run`): that is a failed run,
/// not a rate that was too high.
pub async fn run_max(
    cfg: &LoadConfig,
    p99_limit: Duration,
    steps: usize,
) -> anyhow::Result<MaxSearch> {
    let robots = (cfg.fields * cfg.robots_per_field).max(1) as f64;
    let held = |rate: f64, r: &LoadReport| {
        r.latency_p99_us <= p99_limit.as_micros() as u64 && r.frames_per_s >= 0.95 * rate * robots
    };
    let mut search = MaxSearch {
        runs: Vec::new(),
        best: None,
    };
    // Runs at `rate`; whether it held, or None when its robots failed for good.
    let run_at = async |search: &mut MaxSearch, rate: f64| -> anyhow::Result<Option<bool>> {
        let r = run_load(&LoadConfig {
            rate_hz: rate,
            ..cfg.clone()
        })
        .await?;
        let failed = r.robots_failed > 0;
        let ok = held(rate, &r);
        search.runs.push((rate, r));
        if failed {
            return Ok(None);
        }
        Ok(Some(ok))
    };
    let (mut good, mut bad): (Option<f64>, Option<f64>) = (None, None);
    let mut rate = cfg.rate_hz;
    for _ in 0..12 {
        let Some(ok) = run_at(&mut search, rate).await? else {
            return Ok(search);
        };
        if ok {
            good = Some(rate);
            rate *= 2.0;
        } else {
            bad = Some(rate);
            break;
        }
        if rate > 10_000.0 {
            break;
        }
    }
    if let (Some(mut lo), Some(mut hi)) = (good, bad) {
        for _ in 0..steps {
            let mid = 0.5 * (lo + hi);
            let Some(ok) = run_at(&mut search, mid).await? else {
                return Ok(search);
            };
            if ok {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        good = Some(lo);
    }
    search.best = good;
    Ok(search)
}

/// Runs the load and deletes its fields afterwards, also when it fails or is
/// interrupted (Ctrl-C, SIGTERM: an error after the cleanup).
pub async fn run_load(cfg: &LoadConfig) -> anyhow::Result<LoadReport> {
    check_loopback(&cfg.connection.url)?;
    if !(cfg.rate_hz.is_finite() && (0.01..=10_000.0).contains(&cfg.rate_hz)) {
        bail!("--rate must be in [0.01, 10000] frames per second per robot");
    }
    let mut admin = cfg.connection.connect().await?;
    let prefix = format!("{}{}-", cfg.field_prefix, run_tag());
    let result = tokio::select! {
        r = load(cfg, &prefix) => r,
        () = interrupted() => Err(anyhow::anyhow!("interrupted; the run's fields were deleted")),
    };
    delete_fields_with_prefix(&mut admin, &prefix).await;
    result
}

async fn load(cfg: &LoadConfig, prefix: &str) -> anyhow::Result<LoadReport> {
    let mut clients = Vec::new();
    for _ in 0..cfg.connections.max(1) {
        clients.push(cfg.connection.connect().await?);
    }
    let mut admin = clients[0].clone();
    let server_pid = cfg
        .server_pid
        .or_else(|| crate::proc_stat::listening_pid(&cfg.connection.url));
    let rss_before = server_pid.and_then(crate::proc_stat::rss_kib);
    let recipe = FieldRecipe {
        preset: locus_field::presets::FOUR_LEGGED_2005.into(),
        fusion: proto::BallFusionMode::PerceptRelations,
    };
    let spec = |field_id: &str, r: usize| RobotSpec {
        field_id: field_id.to_string(),
        robot_id: format!("r{r}"),
        team: "load".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    };
    let mut fields = Vec::new();
    for f in 0..cfg.fields {
        let id = format!("{prefix}{f}");
        let field = admin
            .create_field(&id, &recipe.preset, recipe.fusion)
            .await
            .with_context(|| format!("creating field {id}"))?;
        for r in 0..cfg.robots_per_field {
            admin.register_robot(&spec(&id, r)).await?;
        }
        fields.push((id, field.map.unwrap_or_default()));
    }

    let robots = cfg.fields * cfg.robots_per_field;
    let (ceiling_per_s, ceiling_failures) = if cfg.ceiling_duration.is_zero() {
        (0.0, 0)
    } else {
        health_ceiling(&clients, robots.max(1), cfg.ceiling_duration).await?
    };

    let backoff = Backoff {
        give_up_after: cfg.give_up_after,
        ..Backoff::default()
    };
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let probe_connection = cfg.connection.connect().await?;
    let start = Instant::now();
    let Some((measure_from, deadline)) = start
        .checked_add(cfg.warmup)
        .and_then(|m| Some((m, m.checked_add(cfg.duration)?)))
    else {
        bail!("--warmup plus --duration is too long");
    };
    // In a set of its own, so it stops with the run if the run ends early.
    let mut prober = JoinSet::new();
    prober.spawn(probe_health(probe_connection, measure_from, deadline));
    let mut tasks = JoinSet::new();
    let offsets = first_frame_offsets(robots, period, cfg.clocks);
    let mut n = 0usize;
    for (id, map) in &fields {
        for r in 0..cfg.robots_per_field {
            let robot = ReconnectingRobot::new(
                clients[n % clients.len()].clone(),
                spec(id, r),
                Some(recipe.clone()),
                backoff,
            );
            let phase = n as f64 * 0.37;
            tasks.spawn(robot_loop(
                robot,
                id.clone(),
                format!("r{r}"),
                FrameSource {
                    map: map.clone(),
                    percepts: cfg.percepts_per_frame,
                },
                SendTimes {
                    period,
                    first_frame: start + offsets.get(n).copied().unwrap_or_default(),
                    measure_from,
                    deadline,
                },
                phase,
            ));
            n += 1;
        }
    }
    // The server's CPU time from the start of the measured window (the robots run
    // meanwhile; they are joined below).
    tokio::time::sleep_until(measure_from.into()).await;
    let cpu_before = server_pid.and_then(crate::proc_stat::cpu_time);
    let mut total = new_histogram();
    let mut warmup = new_histogram();
    let (mut errors, mut failed) = (0, 0);
    let mut first_failure = None;
    let mut stats = ReconnectStats::default();
    while let Some(joined) = tasks.join_next().await {
        let o = joined.context("robot task panicked")?;
        total.add(&o.latencies).context("merging histograms")?;
        warmup
            .add(&o.warmup_latencies)
            .context("merging histograms")?;
        errors += o.errors;
        failed += usize::from(o.failure.is_some());
        first_failure = first_failure.or(o.failure);
        stats.add(&o.stats);
    }
    // Frames sent in the window over its length (a run whose robots all failed ends
    // early); answers still arriving after it count for it.
    let elapsed = measure_from
        .elapsed()
        .as_secs_f64()
        .min(cfg.duration.as_secs_f64());
    let health = prober
        .join_next()
        .await
        .context("no health prober")?
        .context("health prober panicked")?;
    let frames = total.len();
    let cpu_after = server_pid.and_then(crate::proc_stat::cpu_time);
    let rss_after = server_pid.and_then(crate::proc_stat::rss_kib);
    let server_cpu_us_per_frame = match (cpu_before, cpu_after) {
        (Some(a), Some(b)) if frames > 0 => Some((b - a).as_secs_f64() * 1e6 / frames as f64),
        _ => None,
    };
    let frames_per_s = if elapsed > 0.0 {
        frames as f64 / elapsed
    } else {
        0.0
    };
    Ok(LoadReport {
        ceiling_per_s,
        ceiling_failures,
        share_of_ceiling: if ceiling_per_s > 0.0 {
            frames_per_s / ceiling_per_s
        } else {
            0.0
        },
        server_cpu_us_per_frame,
        server_pid,
        server_rss_before_kib: rss_before,
        server_rss_after_kib: rss_after,
        server_rss_per_robot_kib: match (rss_before, rss_after) {
            (Some(a), Some(b)) if n > 0 => Some((b as f64 - a as f64) / n as f64),
            _ => None,
        },
        robots: n,
        frames,
        errors,
        elapsed_s: elapsed,
        frames_per_s,
        latency_p50_us: total.value_at_quantile(0.50),
        latency_p90_us: total.value_at_quantile(0.90),
        latency_p99_us: total.value_at_quantile(0.99),
        latency_max_us: total.max(),
        field_prefix: prefix.to_string(),
        reconnects: stats.reconnects,
        reregistrations: stats.reregistrations,
        pushbacks: stats.pushbacks,
        max_downtime_s: stats.max_downtime_s,
        last_recovered_unix_us: stats.last_recovered_unix_us,
        robots_failed: failed,
        first_failure,
        health_checks: health.latencies.len(),
        health_failures: health.failures,
        health_p50_us: health.latencies.value_at_quantile(0.50),
        health_p99_us: health.latencies.value_at_quantile(0.99),
        health_max_us: health.latencies.max(),
        clocks: cfg.clocks,
        warmup_s: cfg.warmup.as_secs_f64(),
        warmup_frames: warmup.len(),
        warmup_latency_p99_us: warmup.value_at_quantile(0.99),
        warmup_latency_max_us: warmup.max(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_carry_the_asked_number_of_beacon_percepts() {
        let map = locus_proto::convert::map_to_proto(&locus_field::presets::four_legged_2005());
        let beacons = map.landmarks.len();
        assert!(beacons >= 2);
        for n in [1, 2, beacons, 63] {
            let (frame, pose) = frame_at("f", "r", 7, 0.3, &map, n);
            assert_eq!(frame.flags.len(), n);
            // The beacons in map order, from the first again after the last; each
            // percept is the one `flag_percept` makes of that beacon.
            for (k, flag) in frame.flags.iter().enumerate() {
                let landmark = &map.landmarks[k % beacons];
                assert_eq!(flag.landmark_id, landmark.id);
                assert_eq!(Some(flag), flag_percept(&pose, landmark).as_ref());
            }
            assert!(frame.ball.is_some());
        }
    }

    /// Independent clocks spread the robots' first frames evenly over the period
    /// (every tenth of it holds about a tenth of them), differently per seed;
    /// aligned clocks start them all at once.
    #[test]
    fn independent_clocks_spread_the_first_frames_over_the_period() {
        let period = Duration::from_millis(33);
        let offsets = first_frame_offsets(2000, period, RobotClocks::Independent { seed: 1 });
        assert_eq!(offsets.len(), 2000);
        assert!(offsets.iter().all(|&o| o < period));
        let mut tenths = [0usize; 10];
        for o in &offsets {
            tenths[(10.0 * o.as_secs_f64() / period.as_secs_f64()) as usize] += 1;
        }
        assert!(
            tenths.iter().all(|&k| (140..=260).contains(&k)),
            "{tenths:?}"
        );
        let other = first_frame_offsets(2000, period, RobotClocks::Independent { seed: 2 });
        assert_ne!(offsets, other);
        assert!(
            first_frame_offsets(50, period, RobotClocks::Aligned)
                .iter()
                .all(|o| o.is_zero())
        );
    }

    #[test]
    fn only_loopback_targets_are_accepted() {
        assert!(check_loopback("http://127.0.0.1:50051").is_ok());
        assert!(check_loopback("http://127.1.2.3:1").is_ok());
        assert!(check_loopback("http://[::1]:50051").is_ok());
        assert!(check_loopback("http://localhost:50051").is_ok());
        assert!(check_loopback("http://192.168.1.10:50051").is_err());
        assert!(check_loopback("http://10.0.0.1:50051").is_err());
        assert!(check_loopback("http://example.com:50051").is_err());
    }
}
