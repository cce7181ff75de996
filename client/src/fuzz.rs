//! `locus fuzz`: end-to-end fuzzing of a server on this machine. Seeded random and
//! hostile frames (non-finite and huge numbers, unknown and oversized ids, far-future
//! capture times, sequence jumps, reboots) go over frame streams — in the mode where a
//! refused frame is answered and the stream goes on — and as unary PushFrames.
//!
//! It counts every answer by status and fails (non-zero exit) on a status outside
//! the documented set, a non-finite number in any answer, or a broken stream (what a
//! server panic looks like from outside). Loopback only; bounded by `--frames`.

use crate::load::check_loopback;
use crate::{ConnectOptions, LocusClient, RobotSpec, code_name, proto};
use anyhow::Context;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::time::Instant;
use tokio::sync::mpsc;
use tokio::task::JoinSet;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

/// What a frame may be answered with (the proto's documented codes for frames).
pub const DOCUMENTED: [Code; 5] = [
    Code::Ok,
    Code::InvalidArgument,
    Code::NotFound,
    Code::ResourceExhausted,
    Code::FailedPrecondition,
];

#[derive(Debug, Clone)]
pub struct FuzzConfig {
    /// The server (loopback only) and how to reach it (TLS, token, timeout).
    pub connection: ConnectOptions,
    pub frames: u64,
    pub seed: u64,
    /// Robots, each with its own stream, fuzzed at once.
    pub streams: usize,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FuzzReport {
    pub frames: u64,
    pub elapsed_s: f64,
    /// Answers by status name (OK, INVALID_ARGUMENT, …).
    pub by_status: BTreeMap<String, u64>,
    /// Answers with a status outside the documented set.
    pub undocumented: u64,
    /// Answers holding a NaN or an infinity.
    pub non_finite: u64,
    /// Streams that broke (ended with an error instead of answering).
    pub broken_streams: u64,
    /// The first few failures, described.
    pub failures: Vec<String>,
}

impl FuzzReport {
    pub fn failed(&self) -> bool {
        self.undocumented + self.non_finite + self.broken_streams > 0
    }

    fn count(&mut self, code: Code) {
        *self
            .by_status
            .entry(code_name(code).to_string())
            .or_default() += 1;
        if !DOCUMENTED.contains(&code) {
            self.undocumented += 1;
        }
    }

    fn fail(&mut self, what: String) {
        if self.failures.len() < 10 {
            self.failures.push(what);
        }
    }

    fn merge(&mut self, other: FuzzReport) {
        self.frames += other.frames;
        for (k, v) in other.by_status {
            *self.by_status.entry(k).or_default() += v;
        }
        self.undocumented += other.undocumented;
        self.non_finite += other.non_finite;
        self.broken_streams += other.broken_streams;
        for f in other.failures {
            self.fail(f);
        }
    }
}

/// No NaN or infinity anywhere in a message's numbers (prost's Debug prints them as
/// such; call it on messages whose strings cannot hold those words).
fn finite(message: &impl std::fmt::Debug) -> bool {
    let text = format!("{message:?}");
    !(text.contains("NaN") || text.contains("inf"))
}

/// `finite` for an Estimate: its rejection message may quote the refused number.
fn finite_estimate(e: &proto::Estimate) -> bool {
    let mut numbers = e.clone();
    numbers.rejected = None;
    finite(&numbers)
}

/// A number as a hostile client picks it.
fn number(rng: &mut SmallRng, plain: f64) -> f64 {
    match rng.random_range(0..80) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => 1e300,
        4 => -1e300,
        5 => 5e-324,
        6 => 0.0,
        7 => rng.random_range(-100.0..100.0),
        _ => plain,
    }
}

/// A plain value drawn from `range`, or now and then a hostile one.
fn hostile_in(rng: &mut SmallRng, range: std::ops::Range<f64>) -> f64 {
    let plain = rng.random_range(range);
    number(rng, plain)
}

fn id(rng: &mut SmallRng, usual: &str) -> String {
    match rng.random_range(0..30) {
        0 => String::new(),
        1 => "x".repeat(rng.random_range(60..2000)),
        2 => "ünïcödé".to_string(),
        3 => "unknown-landmark".to_string(),
        _ => usual.to_string(),
    }
}

/// One fuzzed frame of `robot`; `seq` and `time` carry its order between frames.
fn fuzzed_frame(
    rng: &mut SmallRng,
    map: &proto::FieldMap,
    field: &str,
    robot: &str,
    seq: &mut u64,
    time: &mut u64,
) -> proto::Frame {
    // The robot's own order goes on; a hostile value is for this frame only.
    *seq = seq.saturating_add(1);
    *time = time.saturating_add(33_333);
    let sequence = match rng.random_range(0..40) {
        0 => 1,
        1 => seq.saturating_sub(1),
        2 => seq.saturating_add(2_000_000),
        3 => u64::MAX,
        _ => *seq,
    };
    let capture_time_us = match rng.random_range(0..40) {
        0 => 100_000_000_000_000_000,
        1 => 0,
        2 => time.saturating_sub(120_000_000),
        3 => u64::MAX,
        _ => *time,
    };
    let mut frame = proto::Frame {
        field_id: if rng.random_range(0..200) == 0 {
            id(rng, "nowhere")
        } else {
            field.to_string()
        },
        robot_id: robot.to_string(),
        sequence,
        capture_time_us,
        boot_id: if rng.random_range(0..50) == 0 {
            rng.random()
        } else {
            0
        },
        odometry: Some(proto::Odometry {
            dx: hostile_in(rng, -0.05..0.05),
            dy: hostile_in(rng, -0.05..0.05),
            dtheta: hostile_in(rng, -0.1..0.1),
        }),
        ..Default::default()
    };
    if rng.random_bool(0.5) {
        frame.ball = Some(proto::BallPercept {
            bearing: hostile_in(rng, -1.5..1.5),
            distance: hostile_in(rng, 0.1..5.0),
            distance_from_width: rng.random_bool(0.5),
        });
    }
    for _ in 0..rng.random_range(0..4) {
        let l = &map.landmarks[rng.random_range(0..map.landmarks.len())];
        let b: f64 = rng.random_range(-3.0..3.0);
        frame.flags.push(proto::FlagPercept {
            landmark_id: id(rng, &l.id),
            left_bearing: number(rng, b + 0.05),
            right_bearing: number(rng, b),
            distance: rng.random_bool(0.3).then(|| hostile_in(rng, 0.2..6.0)),
        });
    }
    for _ in 0..rng.random_range(0..2) {
        let g = &map.goals[rng.random_range(0..map.goals.len())];
        let b: f64 = rng.random_range(-3.0..3.0);
        frame.goals.push(proto::GoalPercept {
            goal_id: id(rng, &g.id),
            left_post_bearing: rng.random_bool(0.8).then(|| number(rng, b + 0.2)),
            right_post_bearing: rng.random_bool(0.8).then(|| number(rng, b)),
        });
    }
    if rng.random_range(0..100) == 0 {
        // Far over the per-frame percept limit.
        let f = frame.flags.first().cloned().unwrap_or_default();
        frame.flags = vec![f; 200];
    }
    frame
}

/// One robot's share: `frames` frames, nine in ten on its answer-mode stream, the
/// rest as PushFrame.
async fn fuzz_robot(
    mut client: LocusClient,
    map: proto::FieldMap,
    field: String,
    robot: String,
    frames: u64,
    seed: u64,
) -> anyhow::Result<FuzzReport> {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut report = FuzzReport::default();
    let (tx, rx) = mpsc::channel(4);
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    request
        .metadata_mut()
        .insert(locus_proto::INVALID_FRAMES_HEADER, "answer".parse()?);
    let mut estimates = client.raw().stream_frames(request).await?.into_inner();
    let (mut seq, mut time) = (0, 1_000_000);
    for _ in 0..frames {
        let frame = fuzzed_frame(&mut rng, &map, &field, &robot, &mut seq, &mut time);
        report.frames += 1;
        if rng.random_range(0..10) == 0 {
            match client.raw().push_frame(frame).await {
                Ok(e) => {
                    report.count(Code::Ok);
                    if !finite_estimate(e.get_ref()) {
                        report.non_finite += 1;
                        report.fail(format!("non-finite PushFrame answer: {:?}", e.get_ref()));
                    }
                }
                Err(s) => {
                    report.count(s.code());
                    if !DOCUMENTED.contains(&s.code()) {
                        report.fail(format!("PushFrame: {s:?}"));
                    }
                }
            }
            continue;
        }
        if tx.send(frame).await.is_err() {
            report.broken_streams += 1;
            report.fail("the frame stream closed".into());
            break;
        }
        match estimates.message().await {
            Ok(Some(e)) => {
                let code = e
                    .rejected
                    .as_ref()
                    .map_or(Code::Ok, |r| Code::from_i32(r.code));
                report.count(code);
                if !DOCUMENTED.contains(&code) {
                    report.fail(format!("stream answer: {e:?}"));
                }
                if !finite_estimate(&e) {
                    report.non_finite += 1;
                    report.fail(format!("non-finite stream answer: {e:?}"));
                }
            }
            other => {
                report.broken_streams += 1;
                report.fail(format!("the frame stream broke: {other:?}"));
                break;
            }
        }
    }
    Ok(report)
}

/// Runs the fuzzer: creates field `fuzz-SEED`, fuzzes, checks the world, deletes it.
pub async fn run_fuzz(cfg: &FuzzConfig) -> anyhow::Result<FuzzReport> {
    check_loopback(&cfg.connection.url)?;
    let mut client = cfg.connection.connect().await?;
    let field = format!("fuzz-{}", cfg.seed);
    let map = client
        .create_field(
            &field,
            "four-legged-2005",
            proto::BallFusionMode::Unspecified,
        )
        .await
        .context("creating the fuzz field")?
        .map
        .unwrap_or_default();
    let start = Instant::now();
    let streams = cfg.streams.max(1);
    let mut tasks = JoinSet::new();
    for r in 0..streams {
        let robot = format!("fuzz-{r}");
        client
            .register_robot(&RobotSpec {
                field_id: field.clone(),
                robot_id: robot.clone(),
                team: "fuzz".into(),
                localizer: proto::LocalizerKind::Mcl,
                initial_pose: None,
                ignore_modeled_ball: r % 2 == 0,
            })
            .await?;
        let share =
            cfg.frames / streams as u64 + u64::from((r as u64) < cfg.frames % streams as u64);
        let c = cfg.connection.connect().await?;
        let seed = cfg
            .seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(r as u64);
        tasks.spawn(fuzz_robot(
            c,
            map.clone(),
            field.clone(),
            robot,
            share,
            seed,
        ));
    }
    let mut report = FuzzReport::default();
    while let Some(done) = tasks.join_next().await {
        report.merge(done??);
    }
    let world = client.get_world(&field, 100).await?;
    if !finite(&world) {
        report.non_finite += 1;
        report.fail("non-finite GetWorld answer".into());
    }
    client.delete_field(&field).await?;
    report.elapsed_s = start.elapsed().as_secs_f64();
    Ok(report)
}
