//! State survives a restart: an in-process server stopped gracefully and started again
//! on the same data directory gets its fields, robots (team, localizer, frame order),
//! poses and ball back; a restored MCL robot goes on near the truth instead of
//! relocalizing globally. The truth is the walking robot's simulated pose.

use locus_client::frames::{Pose, normalize_angle, pose_from_estimate};
use locus_client::noise::NoiseModel;
use locus_client::{RobotSpec, proto};
use locus_server::config::ServerConfig;
use locus_tests::experiments::{self, Viewer};
use locus_tests::walker::frame;
use locus_tests::{TempDir, TestServer};
use rand::SeedableRng;
use rand::rngs::StdRng;

const HZ: f64 = 30.0;
const FRAME_US: u64 = 33_333;
const BALL: (f64, f64) = (0.6, -0.4);

fn config(dir: &TempDir) -> ServerConfig {
    let mut c = ServerConfig::default();
    c.store.data_dir = dir.path().join("data").display().to_string();
    // Only the snapshot at the graceful shutdown matters here.
    c.store.snapshot_interval_s = 600.0;
    c
}

/// A 0.8 m circle at 0.25 m/s, head panning ±50°.
fn walk(t: f64) -> (Pose, f64) {
    let a = 0.25 / 0.8 * t;
    let pose = Pose {
        x: 0.8 * a.cos(),
        y: 0.8 * a.sin(),
        theta: normalize_angle(a + std::f64::consts::FRAC_PI_2),
    };
    (pose, 50f64.to_radians() * (std::f64::consts::PI * t).sin())
}

/// The walker's noisy frame `k` on `pitch`, the ball in the world.
fn walker_frame(
    map: &proto::FieldMap,
    k: u64,
    capture_time_us: u64,
    prev: &Pose,
    pose: &Pose,
    pan: f64,
    rng: &mut StdRng,
) -> proto::Frame {
    frame(
        map,
        "pitch",
        "walker",
        k,
        capture_time_us,
        prev,
        pose,
        pan,
        Some(BALL),
        NoiseModel::default(),
        true,
        rng,
    )
}

fn spec(field: &str, id: &str, team: &str, localizer: proto::LocalizerKind) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: team.into(),
        localizer,
        initial_pose: None,
        ignore_modeled_ball: false,
    }
}

fn xy(p: &proto::PoseEstimate) -> (f64, f64, f64) {
    let q = p.pose.unwrap_or_default();
    (q.x, q.y, q.theta)
}

/// The part of `wall` within 0.5 m of the foot of the perpendicular from `robot`, as
/// the robot sees it (robot coordinates).
fn wall_seen_from(wall: &proto::Wall, robot: &Pose) -> proto::LineSegment {
    let (a, b) = (wall.start.unwrap(), wall.end.unwrap());
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len = dx.hypot(dy);
    let (ux, uy) = (dx / len, dy / len);
    let t = (robot.x - a.x) * ux + (robot.y - a.y) * uy;
    let to_robot = |s: f64| {
        let (wx, wy) = (a.x + s * ux - robot.x, a.y + s * uy - robot.y);
        let (c, sn) = (robot.theta.cos(), robot.theta.sin());
        proto::Vec2 {
            x: c * wx + sn * wy,
            y: -sn * wx + c * wy,
        }
    };
    proto::LineSegment {
        start: Some(to_robot(t - 0.5)),
        end: Some(to_robot(t + 0.5)),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_on_the_same_data_dir_restores_fields_robots_poses_and_ball() {
    let dir = TempDir::new("store-restart");
    let server = TestServer::start(config(&dir)).await;
    let mut c = server.client().await;
    c.create_field(
        "pitch",
        "four-legged-2005",
        proto::BallFusionMode::PerceptRelations,
    )
    .await
    .unwrap();
    c.create_field(
        "walled",
        "middle-size-2001",
        proto::BallFusionMode::BeliefMerge,
    )
    .await
    .unwrap();
    c.create_field(
        "gone",
        "four-legged-2005",
        proto::BallFusionMode::PerceptRelations,
    )
    .await
    .unwrap();
    c.delete_field("gone").await.unwrap();
    // The configured field: deleted through the API, it must stay deleted.
    c.delete_field("default").await.unwrap();
    let map = c.get_field("pitch").await.unwrap().map.unwrap();
    c.register_robot(&spec("pitch", "walker", "blue", proto::LocalizerKind::Mcl))
        .await
        .unwrap();
    let mut kf_spec = spec("walled", "kf", "red", proto::LocalizerKind::BorderKalman);
    let kf_pose = Pose {
        x: 0.5,
        y: 0.3,
        theta: 0.4,
    };
    kf_spec.initial_pose = Some(locus_client::frames::pose_with_sigma(&kf_pose, 0.2, 0.2));
    c.register_robot(&kf_spec).await.unwrap();
    // Seeing one wall narrows the Kalman belief across it and in heading only; then
    // walking 0.6 m turns the heading's σ into position σ: a covariance with
    // correlations, which the store must keep.
    let walled_map = c.get_field("walled").await.unwrap().map.unwrap();
    for k in 1..=4 {
        let walks = k == 4;
        c.push_frame(proto::Frame {
            field_id: "walled".into(),
            robot_id: "kf".into(),
            sequence: k,
            capture_time_us: k * FRAME_US,
            odometry: Some(proto::Odometry {
                dx: if walks { 0.6 } else { 0.0 },
                ..Default::default()
            }),
            border_lines: if walks {
                vec![]
            } else {
                vec![wall_seen_from(&walled_map.walls[0], &kf_pose)]
            },
            ..Default::default()
        })
        .await
        .unwrap();
    }

    // A robot standing with every flag and the ball in view models the ball.
    let eye = Viewer {
        robot_id: "eye".into(),
        pose: Pose {
            x: -1.2,
            y: 0.5,
            theta: -0.9,
        },
        flags: map.landmarks.iter().map(|l| l.id.clone()).collect(),
        goals: vec![],
        sees_ball: true,
    };
    let mut eye_spec = spec("pitch", "eye", "blue", proto::LocalizerKind::Mcl);
    eye_spec.initial_pose = Some(locus_client::frames::pose_with_sigma(&eye.pose, 0.05, 0.05));
    c.register_robot(&eye_spec).await.unwrap();
    let mut eye_stream = c.open_frame_stream().await.unwrap();

    // 10 s of walking: the walker localizes, the ball is modeled.
    let mut rng = StdRng::seed_from_u64(7);
    let mut prev = walk(0.0).0;
    let frames = (10.0 * HZ) as u64;
    let mut s = c.open_frame_stream().await.unwrap();
    for k in 1..=frames {
        let (pose, pan) = walk(k as f64 / HZ);
        let f = walker_frame(&map, k, k * FRAME_US, &prev, &pose, pan, &mut rng);
        s.exchange(f).await.unwrap();
        prev = pose;
        let f = experiments::frame(
            &map,
            &eye,
            "pitch",
            k,
            k * FRAME_US + 1_000,
            BALL,
            proto::Odometry::default(),
            NoiseModel::default(),
            &mut rng,
        );
        eye_stream.exchange(f).await.unwrap();
    }
    s.finish();
    eye_stream.finish();
    let before = c.get_world("pitch", 0).await.unwrap();
    let walker = &before.robots[1];
    assert_eq!(walker.robot_id, "walker");
    let pose_before = walker.pose.unwrap();
    assert_eq!(
        pose_before.quality,
        proto::Quality::Good as i32,
        "{pose_before:?}"
    );
    let ball_before = before.ball.clone().unwrap();
    assert!(ball_before.available);
    let kf_before = c.get_world("walled", 0).await.unwrap().robots[0].clone();
    let stopping = std::time::Instant::now();
    server.stop().await.unwrap();

    let server = TestServer::start(config(&dir)).await;
    let mut c = server.client().await;
    let ids: Vec<String> = c
        .list_fields()
        .await
        .unwrap()
        .into_iter()
        .map(|f| f.field_id)
        .collect();
    assert_eq!(ids, ["pitch", "walled"], "deleted fields stay deleted");
    assert_eq!(c.get_field("pitch").await.unwrap().map.unwrap(), map);
    let after = c.get_world("pitch", 0).await.unwrap();
    let ids: Vec<&str> = after.robots.iter().map(|r| r.robot_id.as_str()).collect();
    assert_eq!(ids, ["eye", "walker"]);
    let w = &after.robots[1];
    assert_eq!((w.robot_id.as_str(), w.team.as_str()), ("walker", "blue"));
    assert_eq!(w.localizer, proto::LocalizerKind::Mcl as i32);
    assert_eq!(
        (w.frames, w.last_sequence),
        (walker.frames, walker.last_sequence)
    );
    // The particles restart around the saved pose: their mean is within a few
    // standard errors of it (σ ≈ the saved σ, 300 particles).
    let (x0, y0, t0) = xy(&pose_before);
    let (x1, y1, t1) = xy(&w.pose.unwrap());
    assert!((x1 - x0).hypot(y1 - y0) < 0.03, "{x0},{y0} -> {x1},{y1}");
    assert!(normalize_angle(t1 - t0).abs() < 0.03, "{t0} -> {t1}");
    let ball = after.ball.unwrap();
    assert!(ball.available);
    // The saved estimate (to rounding: the last digits may differ, 1e-16 m seen; a
    // ball the store lost would restart metres away).
    let (p, q) = (ball.position.unwrap(), ball_before.position.unwrap());
    assert!(
        (p.x - q.x).hypot(p.y - q.y) < 1e-9,
        "the saved ball estimate: {p:?} vs {q:?}"
    );
    let kf = &c.get_world("walled", 0).await.unwrap().robots[0];
    assert_eq!((kf.robot_id.as_str(), kf.team.as_str()), ("kf", "red"));
    assert_eq!(kf.localizer, proto::LocalizerKind::BorderKalman as i32);
    let (kx0, ky0, _) = xy(&kf_before.pose.unwrap());
    let (kx1, ky1, _) = xy(&kf.pose.unwrap());
    assert!(
        (kx1 - kx0).hypot(ky1 - ky0) < 1e-9,
        "the Kalman mean is the saved one"
    );
    // Its covariance is the saved one, correlations and all, grown on the diagonal
    // only (by at most the configured growth over the few seconds this test is down).
    let cov = |e: &proto::RobotState| e.pose.unwrap().covariance.unwrap();
    let (c0, c1) = (cov(&kf_before), cov(kf));
    assert!(
        [c0.xy, c0.xt, c0.yt].iter().any(|v| v.abs() > 1e-5),
        "the wall and the walk correlate the belief: {c0:?}"
    );
    for (a, b, name) in [
        (c0.xy, c1.xy, "xy"),
        (c0.xt, c1.xt, "xt"),
        (c0.yt, c1.yt, "yt"),
    ] {
        assert!((a - b).abs() < 1e-12, "{name}: {a} saved, {b} restored");
    }
    // At most the configured growth over the time between the snapshot (taken while
    // stopping) and now.
    let store = locus_server::config::StoreConfig::default();
    let rate = store
        .pose_sigma_growth_m_per_s
        .max(store.heading_sigma_growth_rad_per_s);
    let max_growth = (rate * stopping.elapsed().as_secs_f64()).powi(2) + 1e-5;
    for (a, b, name) in [
        (c0.xx, c1.xx, "xx"),
        (c0.yy, c1.yy, "yy"),
        (c0.tt, c1.tt, "tt"),
    ] {
        assert!(
            b > a && b < a + max_growth,
            "{name}: {a} saved, {b} restored"
        );
    }

    // The frame order was restored: the last sequence again is stale, the next one is
    // accepted; and the robot walks on near the truth at once (a global restart would
    // be metres off in its first frames).
    let (pose, pan) = walk((frames + 1) as f64 / HZ);
    let stale = walker_frame(
        &map,
        frames,
        (frames + 1) * FRAME_US,
        &prev,
        &pose,
        pan,
        &mut rng,
    );
    let e = c.push_frame(stale).await.unwrap_err().to_string();
    assert!(e.contains("sequence"), "{e}");
    let mut s = c.open_frame_stream().await.unwrap();
    let mut worst = 0.0f64;
    for k in frames + 1..=frames + 15 {
        let (pose, pan) = walk(k as f64 / HZ);
        let f = walker_frame(&map, k, k * FRAME_US, &prev, &pose, pan, &mut rng);
        let est = s.exchange(f).await.unwrap();
        let (p, _) = pose_from_estimate(&est);
        worst = worst.max((p.x - pose.x).hypot(p.y - pose.y));
        prev = pose;
    }
    // The walk localizes within 0.1 m (self_localization.rs); 0.25 m leaves room for
    // the grown covariance.
    assert!(
        worst < 0.25,
        "worst position error after the restart {worst} m"
    );
    server.stop().await.unwrap();
}
