//! Monte-Carlo self-localization through the real gRPC API with simulated frames:
//! a walking robot with a scanning head, the paper's Experiment C, and kidnapping.
//! Fixed seeds; Table-1 noise correlated within each image.

use locus_client::frames::{Pose, normalize_angle, pose_from_estimate};
use locus_client::noise::NoiseModel;
use locus_client::{LocusClient, RobotSpec, proto};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::experiments::{Viewer, frame as still_frame};
use locus_tests::walker::frame;
use rand::SeedableRng;
use rand::rngs::StdRng;

const HZ: f64 = 30.0;
const FRAME_US: u64 = 33_333;

fn register(field: &str, id: &str) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    }
}

fn pose_of(e: &proto::Estimate) -> (Pose, f64, i32) {
    let (pose, entropy) = pose_from_estimate(e);
    (pose, entropy, e.pose.unwrap().quality)
}

fn errors(est: &Pose, truth: &Pose) -> (f64, f64) {
    (
        (est.x - truth.x).hypot(est.y - truth.y),
        normalize_angle(est.theta - truth.theta).abs(),
    )
}

/// Walks a figure of a 0.8 m circle at 0.25 m/s, head panning ±50° every 2 s.
fn walk(t: f64) -> (Pose, f64) {
    let w = 0.25 / 0.8;
    let a = w * t;
    let pose = Pose {
        x: 0.8 * a.cos(),
        y: 0.8 * a.sin(),
        theta: normalize_angle(a + std::f64::consts::FRAC_PI_2),
    };
    let pan = 50f64.to_radians() * (std::f64::consts::PI * t).sin();
    (pose, pan)
}

#[tokio::test]
async fn walking_robot_localizes_within_10cm_and_5deg() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let map = c.get_field("default").await.unwrap().map.unwrap();
    c.register_robot(&register("default", "walker"))
        .await
        .unwrap();
    let mut s = c.open_frame_stream().await.unwrap();
    let mut rng = StdRng::seed_from_u64(41);
    let (mut sq_pos, mut sq_theta, mut n) = (0.0, 0.0, 0);
    let mut seen = 0usize;
    let mut prev = walk(0.0).0;
    let frames = (20.0 * HZ) as u64;
    for k in 1..=frames {
        let t = k as f64 / HZ;
        let (pose, pan) = walk(t);
        let f = frame(
            &map,
            "default",
            "walker",
            k,
            k * FRAME_US,
            &prev,
            &pose,
            pan,
            None,
            NoiseModel::default(),
            true,
            &mut rng,
        );
        seen += f.flags.len() + f.goals.len();
        let e = s.exchange(f).await.unwrap();
        prev = pose;
        if std::env::var("LOCUS_DEBUG").is_ok() && k % 15 == 0 {
            let (est, h, q) = pose_of(&e);
            let (dp, dt) = errors(&est, &pose);
            println!(
                "t={t:5.2} err {dp:.3} m {:.1}° H {h:.2} q {q} est ({:+.2},{:+.2},{:+.2}) truth ({:+.2},{:+.2},{:+.2})",
                dt.to_degrees(),
                est.x,
                est.y,
                est.theta,
                pose.x,
                pose.y,
                pose.theta
            );
        }
        // Converged after 5 s; RMSE over the remaining 15 s.
        if t > 5.0 {
            let (est, _, _) = pose_of(&e);
            let (dp, dt) = errors(&est, &pose);
            sq_pos += dp * dp;
            sq_theta += dt * dt;
            n += 1;
        }
    }
    let rmse_pos = (sq_pos / n as f64).sqrt();
    let rmse_theta = (sq_theta / n as f64).sqrt().to_degrees();
    println!(
        "walking robot: {:.1} landmarks/s seen, RMSE {:.3} m and {:.2}° after convergence",
        seen as f64 / 20.0,
        rmse_pos,
        rmse_theta
    );
    assert!(seen as f64 / 20.0 >= 2.0);
    assert!(rmse_pos <= 0.10, "position RMSE {rmse_pos:.3} m");
    assert!(rmse_theta <= 5.0, "heading RMSE {rmse_theta:.2}°");
    server.stop().await.unwrap();
}

#[tokio::test]
async fn kidnapped_robot_recovers_within_3s() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let map = c.get_field("default").await.unwrap().map.unwrap();
    c.register_robot(&register("default", "kid")).await.unwrap();
    let mut s = c.open_frame_stream().await.unwrap();
    // LOCUS_SEED overrides the fixed seed, for sweeping many seeds by hand.
    let seed = std::env::var("LOCUS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(43);
    let mut rng = StdRng::seed_from_u64(seed);
    // Stands at A turning its head for 6 s, is carried 2 m and turned 90° (no odometry
    // says so), then stands at B.
    let a = Pose {
        x: -1.0,
        y: -0.3,
        theta: 0.3,
    };
    let b = Pose {
        x: 1.0,
        y: -0.3,
        theta: normalize_angle(0.3 + std::f64::consts::FRAC_PI_2),
    };
    let kidnap_at = (6.0 * HZ) as u64;
    let mut before = f64::NAN;
    let mut recovered_after = None;
    for k in 1..=(12.0 * HZ) as u64 {
        let t = k as f64 / HZ;
        let truth = if k <= kidnap_at { a } else { b };
        let pan = 70f64.to_radians() * (std::f64::consts::PI * t / 1.5).sin();
        let f = frame(
            &map,
            "default",
            "kid",
            k,
            k * FRAME_US,
            &truth,
            &truth,
            pan,
            None,
            NoiseModel::default(),
            true,
            &mut rng,
        );
        let e = s.exchange(f).await.unwrap();
        let (est, h, q) = pose_of(&e);
        let err = errors(&est, &truth).0;
        if std::env::var("LOCUS_DEBUG").is_ok() && k % 10 == 0 {
            println!(
                "t={t:5.2} err {err:.3} H {h:.2} q {q} est ({:+.2},{:+.2},{:+.2})",
                est.x, est.y, est.theta
            );
        }
        if k == kidnap_at {
            before = err;
        }
        if k > kidnap_at && recovered_after.is_none() && err < 0.20 {
            recovered_after = Some((k - kidnap_at) as f64 / HZ);
        }
        if let Some(r) = recovered_after
            && err >= 0.20
            && (k - kidnap_at) as f64 / HZ > r + 1.0
        {
            // Must stay recovered; count from the last time it was off.
            recovered_after = None;
        }
    }
    println!(
        "kidnapping: error before {before:.3} m, back within 20 cm after {recovered_after:?} s"
    );
    assert!(
        before < 0.2,
        "localized before the kidnapping: {before:.3} m"
    );
    let r = recovered_after.expect("recovered from the kidnapping");
    assert!(r <= 3.0, "recovered after {r:.2} s");
    server.stop().await.unwrap();
}

/// One Experiment C run; returns robot r1's final (pose error, entropy).
async fn experiment_c(use_ball: bool, seed: u64) -> (f64, f64) {
    let mut config = ServerConfig::default();
    config.mcl.use_modeled_ball = use_ball;
    let server = TestServer::start(config).await;
    let mut c: LocusClient = server.client().await;
    let map = c.get_field("default").await.unwrap().map.unwrap();
    let ball = (0.0, 0.6);
    let viewers = [
        Viewer {
            robot_id: "r1".into(),
            pose: Pose {
                x: -0.5,
                y: -0.4,
                theta: 1.5,
            },
            flags: vec!["yellow-over-pink".into()],
            goals: vec![],
            sees_ball: true,
        },
        Viewer {
            robot_id: "r2".into(),
            pose: Pose {
                x: 0.5,
                y: -0.4,
                theta: 1.6,
            },
            flags: vec!["sky-blue-over-pink".into()],
            goals: vec![],
            sees_ball: true,
        },
    ];
    for v in &viewers {
        c.register_robot(&register("default", &v.robot_id))
            .await
            .unwrap();
    }
    let mut streams = Vec::new();
    for _ in &viewers {
        streams.push(c.open_frame_stream().await.unwrap());
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let mut last = None;
    for k in 1..=(3.0 * HZ) as u64 {
        for (vi, v) in viewers.iter().enumerate() {
            let f = still_frame(
                &map,
                v,
                "default",
                k,
                k * FRAME_US + vi as u64 * 1000,
                ball,
                proto::Odometry::default(),
                NoiseModel::default(),
                &mut rng,
            );
            let e = streams[vi].exchange(f).await.unwrap();
            if vi == 0 {
                last = Some(e);
            }
        }
    }
    let (est, entropy, _) = pose_of(&last.unwrap());
    server.stop().await.unwrap();
    (errors(&est, &viewers[0].pose).0, entropy)
}

#[tokio::test]
async fn experiment_c_modeled_ball_improves_self_localization() {
    let (err_with, h_with) = experiment_c(true, 7).await;
    let (err_without, h_without) = experiment_c(false, 7).await;
    println!(
        "Experiment C, robot r1 after 3 s: with modeled ball {err_with:.3} m, {h_with:.2} bits; \
         without {err_without:.3} m, {h_without:.2} bits"
    );
    assert!(
        h_with + 1.0 <= h_without,
        "entropy {h_with:.2} vs {h_without:.2} bits"
    );
    assert!(
        err_with < err_without,
        "error {err_with:.3} vs {err_without:.3} m"
    );
    assert!(
        err_with < 0.3,
        "with the modeled ball r1 is {err_with:.3} m off"
    );
}
