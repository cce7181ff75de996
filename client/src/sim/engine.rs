//! Drives the server as a team of robots would: every simulated robot has its own
//! connection and one frame stream per compared method, and sends a frame at each of
//! its capture times — in simulated time as fast as the server answers (lockstep), or
//! paced to the wall clock. Frames may be dropped (the odometry then adds up into the
//! next one) or delayed (sent after the robot's next capture time). The streams
//! reconnect by themselves (`reconnect`).

use super::ml::MlFrame;
use super::world::{SimBall, SimRobot, compose, others, percepts};
use crate::frames::{Pose, normalize_angle, pose_from_estimate, pose_nees};
use crate::noise::{ImageNoise, NoiseModel};
use crate::reconnect::{Backoff, ReconnectStats, ReconnectingRobot};
use crate::{ClientError, ConnectOptions, RobotSpec, proto};
use indicatif::{ProgressBar, ProgressStyle};
use locus_field::observation::AiboCamera;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::{Duration, Instant};

/// One compared method: the field the frames go to and each sim robot's id there.
#[derive(Debug, Clone)]
pub struct Target {
    pub field_id: String,
    pub robot_ids: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct EngineOptions {
    /// Where each robot connects, and how (TLS, token, timeout).
    pub connection: ConnectOptions,
    pub realtime: bool,
    pub drop_probability: f64,
    pub delay_probability: f64,
    pub noise: NoiseModel,
    pub camera: AiboCamera,
    pub progress: bool,
    pub seed: u64,
}

/// One Estimate the server returned, against the truth at the frame's capture time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub time_s: f64,
    pub method: usize,
    pub robot: usize,
    pub pose_error_m: f64,
    pub heading_error_rad: f64,
    pub pose_entropy_bits: f64,
    /// The truth's NEES under the reported pose covariance (`frames::pose_nees`).
    pub pose_nees: Option<f64>,
    /// None while the ball model has no estimate.
    pub ball_error_m: Option<f64>,
    pub ball_entropy_bits: Option<f64>,
    /// The estimated ball speed, m/s.
    pub ball_speed_mps: Option<f64>,
    /// How many modes the ball estimate has, and the distance from the truth to the
    /// nearest one, m (None without modes).
    pub ball_modes: Option<usize>,
    pub ball_nearest_mode_error_m: Option<f64>,
    /// Some exactly when this frame had a ball percept: the error of the robot's own
    /// ball estimate (its estimated pose and that percept) against the truth, m.
    pub own_ball_error_m: Option<f64>,
}

/// What a run returned: every answer against the truth, what riding out server
/// restarts cost, and per robot the percepts of every frame it sent (for a batch
/// maximum-likelihood reference from the same frames).
pub struct EngineRun {
    pub samples: Vec<Sample>,
    pub reconnects: ReconnectStats,
    pub percepts: Vec<Vec<MlFrame>>,
}

struct Outgoing {
    frame: proto::Frame,
    time_s: f64,
    truth: Pose,
    ball: (f64, f64),
}

/// Streams every robot's frames to every target and returns what came back, with
/// what reconnecting cost and what was sent. `specs[m][r]` registered robot `r` on target `m`: a robot
/// the server forgot is registered again with it. A robot that fails for good (its
/// server stayed away, or refused it) fails the run.
pub async fn run_engine(
    map: &proto::FieldMap,
    robots: &[SimRobot],
    ball: &SimBall,
    targets: &[Target],
    specs: &[Vec<RobotSpec>],
    opts: &EngineOptions,
) -> Result<EngineRun, ClientError> {
    // Each robot its own connection, with one stream per method.
    let mut streams: Vec<Vec<ReconnectingRobot>> = Vec::new();
    for r in 0..robots.len() {
        let c = opts.connection.connect().await?;
        let mut per = Vec::new();
        for m in 0..targets.len() {
            let spec = specs
                .get(m)
                .and_then(|s| s.get(r))
                .cloned()
                .ok_or_else(|| ClientError::Invalid(format!("no registration of robot {r}")))?;
            per.push(ReconnectingRobot::new(
                c.clone(),
                spec,
                None,
                Backoff::default(),
            ));
        }
        streams.push(per);
    }
    // All capture times in order.
    let mut events: Vec<(f64, usize, usize)> = robots
        .iter()
        .enumerate()
        .flat_map(|(r, robot)| {
            (0..robot.steps.len()).map(move |k| (robot.offset_s + robot.steps[k].time_s, r, k))
        })
        .collect();
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let bar = if opts.progress {
        let b = ProgressBar::new(events.len() as u64);
        b.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed_precise} ETA {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let mut current: Vec<Pose> = robots
        .iter()
        .map(|r| {
            r.steps.first().map_or(
                Pose {
                    x: 0.0,
                    y: 0.0,
                    theta: 0.0,
                },
                |s| s.truth,
            )
        })
        .collect();
    let mut pending: Vec<Option<proto::Odometry>> = vec![None; robots.len()];
    let mut held: Vec<Option<Outgoing>> = (0..robots.len()).map(|_| None).collect();
    let mut sequence = vec![0u64; robots.len()];
    let mut samples = Vec::new();
    let mut sent: Vec<Vec<MlFrame>> = vec![Vec::new(); robots.len()];
    let start = Instant::now();
    for &(t, r, k) in &events {
        let step = robots[r].steps[k];
        current[r] = step.truth;
        let odometry = match pending[r].take() {
            Some(p) => compose(p, step.odometry),
            None => step.odometry,
        };
        if rng.random::<f64>() < opts.drop_probability {
            pending[r] = Some(odometry);
            bar.inc(1);
            continue;
        }
        let others = others(&current, r);
        let (ball_at, _) = ball.at(t);
        let img = ImageNoise::new(opts.noise, &mut rng);
        let pan = robots[r].head.pan(t);
        let (b, flags, goals) = percepts(
            map,
            &opts.camera,
            &robots[r].view,
            &step.truth,
            pan,
            Some(ball_at),
            &others,
            &img,
            &mut rng,
        );
        sequence[r] += 1;
        let out = Outgoing {
            frame: proto::Frame {
                sequence: sequence[r],
                capture_time_us: (t * 1e6).round() as u64,
                odometry: Some(odometry),
                ball: b,
                flags,
                goals,
                ..Default::default()
            },
            time_s: t,
            truth: step.truth,
            ball: ball_at,
        };
        if opts.realtime {
            let due = start + Duration::from_secs_f64(t.max(0.0));
            tokio::time::sleep_until(due.into()).await;
        }
        let mut to_send = Vec::new();
        to_send.extend(held[r].take());
        if rng.random::<f64>() < opts.delay_probability {
            held[r] = Some(out);
        } else {
            to_send.push(out);
        }
        for o in to_send {
            sent[r].push(MlFrame {
                ball: o.frame.ball,
                flags: o.frame.flags.clone(),
                goals: o.frame.goals.clone(),
            });
            for (m, target) in targets.iter().enumerate() {
                let mut frame = o.frame.clone();
                frame.field_id = target.field_id.clone();
                frame.robot_id = target.robot_ids[r].clone();
                if let Some(e) = streams[r][m].exchange(frame).await? {
                    samples.push(sample(&e, &o, m, r));
                }
            }
        }
        bar.inc(1);
    }
    let mut stats = ReconnectStats::default();
    for per in &mut streams {
        for s in per {
            s.finish();
            stats.add(&s.stats);
        }
    }
    bar.finish_and_clear();
    Ok(EngineRun {
        samples,
        reconnects: stats,
        percepts: sent,
    })
}

fn sample(e: &proto::Estimate, o: &Outgoing, method: usize, robot: usize) -> Sample {
    let (p, pose_entropy_bits) = pose_from_estimate(e);
    let ball = e.ball.as_ref().filter(|b| b.available);
    let error = |q: &proto::Vec2| (q.x - o.ball.0).hypot(q.y - o.ball.1);
    let ball_error_m = ball.map(|b| error(&b.position.unwrap_or_default()));
    let ball_entropy_bits = ball.map(|b| b.entropy_bits);
    let ball_speed_mps = ball.map(|b| {
        let v = b.velocity.unwrap_or_default();
        v.x.hypot(v.y)
    });
    let ball_modes = ball.map(|b| b.modes.len());
    let ball_nearest_mode_error_m = ball.and_then(|b| {
        b.modes
            .iter()
            .filter_map(|m| m.position.as_ref().map(error))
            .min_by(f64::total_cmp)
    });
    // The robot's own estimate: its pose as the server estimated it, and its percept.
    let own_ball_error_m = o.frame.ball.as_ref().map(|b| {
        let heading = p.theta + b.bearing;
        let own = (
            p.x + b.distance * heading.cos(),
            p.y + b.distance * heading.sin(),
        );
        (own.0 - o.ball.0).hypot(own.1 - o.ball.1)
    });
    Sample {
        time_s: o.time_s,
        method,
        robot,
        pose_error_m: (p.x - o.truth.x).hypot(p.y - o.truth.y),
        heading_error_rad: normalize_angle(p.theta - o.truth.theta).abs(),
        pose_entropy_bits,
        pose_nees: pose_nees(e, &o.truth),
        ball_error_m,
        ball_entropy_bits,
        ball_speed_mps,
        ball_modes,
        ball_nearest_mode_error_m,
        own_ball_error_m,
    }
}
