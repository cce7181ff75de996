//! A rolling ball seen by two localized robots: after 1 s of frames at 30 Hz the
//! shared ball model has its velocity within 10 % and its position within 10 cm.
//!
//! The ball is kicked at 1.58 m/s; the robots stand 1–1.5 m from its path. The
//! velocity comes from the ball model's Kalman track of its dominant mode. At the
//! fixed seed 1 (as in the other experiments): 0.027 m and 3 % (2026-12-23). Over
//! seeds 1–20 (`LOCUS_SEED=N cargo test -p locus-tests --test rolling_ball --
//! --nocapture`) all are within 4.3 cm and 6 % (with the own-ball relation's full
//! covariance; before it 14 were within 10 % and 10 cm: one frame's position fix
//! scatters by 0.1–0.25 m).

use locus_client::frames::Pose;
use locus_client::noise::NoiseModel;
use locus_client::{RobotSpec, proto};
use locus_field::motion::roll;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::experiments::{Viewer, frame};
use rand::SeedableRng;
use rand::rngs::StdRng;

#[tokio::test]
async fn rolling_ball_velocity_and_position() {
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
    // LOCUS_SEED overrides the fixed seed, for sweeping many seeds by hand.
    let seed = std::env::var("LOCUS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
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
        "rolling ball after 1 s: position error {pos_err:.3} m, velocity ({:+.2}, {:+.2}) vs ({:+.2}, {:+.2}) m/s, error {:.0} %",
        v.x,
        v.y,
        truth.2,
        truth.3,
        100.0 * vel_err / speed
    );
    assert!(pos_err <= 0.10, "position {pos_err:.3} m off");
    assert!(
        vel_err <= 0.10 * speed,
        "velocity error {vel_err:.3} m/s of {speed:.3}"
    );
    server.stop().await.unwrap();
}
