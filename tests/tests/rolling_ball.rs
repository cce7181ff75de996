//! A rolling ball seen by two localized robots: after 1 s of frames at 30 Hz the
//! shared ball model has its velocity within 10 % and its position within 10 cm,
//! over seeds 1–20 (the median within 2 cm, 18 of 20 within 5 cm).
//!
//! The ball is kicked at 1.58 m/s; the robots stand 1–1.5 m from its path. The
//! velocity comes from the ball model's Kalman track of its dominant mode, the
//! position from the batch fix's rolling path. 2026-12-25, the fix on a ball this
//! fast (`[ball_fix] max_speed_mps` 10): median 0.008 m, 18 of 20 within 1.6 cm, the
//! worst 0.050 m, velocities within 6 %; with the fix held off above 1 m/s (the
//! default before) median 0.026 m, the worst 0.045 m (the filter's track alone).
//! `LOCUS_SEED=N cargo test -p locus-tests --test rolling_ball -- --nocapture` runs
//! one seed (`LOCUS_DEBUG=1` prints every answer).

use locus_client::frames::Pose;
use locus_client::noise::NoiseModel;
use locus_client::{RobotSpec, proto};
use locus_field::motion::roll;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::experiments::{Viewer, frame};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// The position error (m) and the velocity error's share of the speed after 1 s of
/// the rolling ball at `seed`, against a fresh default server.
async fn rolling_ball_errors(seed: u64) -> (f64, f64) {
    let config = ServerConfig::default();
    let decel = config.ball_model.deceleration_mps2;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    let map = c.get_field("default").await.unwrap().map.unwrap();
    let all_flags: Vec<String> = map.landmarks.iter().map(|l| l.id.clone()).collect();
    let viewers = [
        Viewer {
            robot_id: "r1".into(),
            pose: Pose {
                x: -1.2,
                y: 0.5,
                theta: -0.9,
            },
            flags: all_flags.clone(),
            goals: vec![],
            sees_ball: true,
        },
        Viewer {
            robot_id: "r2".into(),
            pose: Pose {
                x: 0.3,
                y: -1.0,
                theta: 2.7,
            },
            flags: all_flags,
            goals: vec![],
            sees_ball: true,
        },
    ];
    let mut streams = Vec::new();
    for v in &viewers {
        c.register_robot(&RobotSpec {
            field_id: "default".into(),
            robot_id: v.robot_id.clone(),
            team: "blue".into(),
            localizer: proto::LocalizerKind::Mcl,
            initial_pose: Some(proto::PoseWithSigma {
                pose: Some(proto::Pose2 {
                    x: v.pose.x,
                    y: v.pose.y,
                    theta: v.pose.theta,
                }),
                sigma_xy: 0.05,
                sigma_theta: 0.05,
            }),
            ignore_modeled_ball: false,
        })
        .await
        .unwrap();
        streams.push(c.open_frame_stream().await.unwrap());
    }
    let start = (-1.4, -0.7, 1.5, 0.5);
    let mut rng = StdRng::seed_from_u64(seed);
    let mut last = None;
    let mut truth = (start.0, start.1, start.2, start.3);
    for k in 1..=30u64 {
        for (vi, v) in viewers.iter().enumerate() {
            let t_us = k * 33_333 + vi as u64 * 1_000;
            let t = t_us as f64 * 1e-6;
            truth = roll(start.0, start.1, start.2, start.3, t, decel);
            let f = frame(
                &map,
                v,
                "default",
                k,
                t_us,
                (truth.0, truth.1),
                proto::Odometry::default(),
                NoiseModel::default(),
                &mut rng,
            );
            last = Some(streams[vi].exchange(f).await.unwrap());
            if std::env::var_os("LOCUS_DEBUG").is_some() {
                let e = last.as_ref().unwrap();
                let b = e.ball.as_ref().unwrap();
                let (p, v) = (b.position.unwrap(), b.velocity.unwrap());
                let pose = e.pose.as_ref().unwrap();
                println!(
                    "k {k} robot {vi}: ball ({:+.3}, {:+.3}) v ({:+.2}, {:+.2}) truth ({:+.3}, {:+.3}) modes {} entropy {:.2} pose quality {:?}",
                    p.x,
                    p.y,
                    v.x,
                    v.y,
                    truth.0,
                    truth.1,
                    b.modes.len(),
                    b.entropy_bits,
                    pose.quality
                );
            }
        }
    }
    let ball = last.unwrap().ball.unwrap();
    let p = ball.position.unwrap();
    let v = ball.velocity.unwrap();
    let pos_err = (p.x - truth.0).hypot(p.y - truth.1);
    let speed = truth.2.hypot(truth.3);
    let vel_err = (v.x - truth.2).hypot(v.y - truth.3);
    println!(
        "rolling ball seed {seed} after 1 s: position error {pos_err:.3} m, velocity ({:+.2}, {:+.2}) vs ({:+.2}, {:+.2}) m/s, error {:.0} %",
        v.x,
        v.y,
        truth.2,
        truth.3,
        100.0 * vel_err / speed
    );
    server.stop().await.unwrap();
    (pos_err, vel_err / speed)
}

#[tokio::test]
async fn rolling_ball_velocity_and_position() {
    // LOCUS_SEED runs that one seed, for looking at it by hand.
    let seeds: Vec<u64> = match std::env::var("LOCUS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        Some(seed) => vec![seed],
        None => (1..=20).collect(),
    };
    let mut positions = Vec::new();
    for &seed in &seeds {
        let (pos_err, vel_share) = rolling_ball_errors(seed).await;
        assert!(pos_err <= 0.10, "seed {seed}: position {pos_err:.3} m off");
        assert!(
            vel_share <= 0.10,
            "seed {seed}: velocity {:.0} % off",
            100.0 * vel_share
        );
        positions.push(pos_err);
    }
    positions.sort_by(f64::total_cmp);
    let median = positions[positions.len() / 2];
    let within = positions.iter().filter(|&&e| e <= 0.05).count();
    println!(
        "rolling ball: median position error {median:.3} m, {within} of {} within 5 cm",
        positions.len()
    );
    if seeds.len() == 20 {
        assert!(median <= 0.02, "median position error {median:.3} m");
        assert!(within >= 18, "{within} of 20 within 5 cm");
    }
}
