//! The locus.v1 API end to end: fields, robots, frame streams, world, and every
//! validation error, against the real server on 127.0.0.1:0.

use locus_client::frames::{Pose, ball_percept, flag_percept};
use locus_client::proto::{self, create_field_request::Source};
use locus_client::{LocusClient, RobotSpec};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::step_frame as frame;
use std::time::Duration;
use tonic::Code;

fn start_pose(x: f64, y: f64, theta: f64) -> Option<proto::PoseWithSigma> {
    Some(proto::PoseWithSigma {
        pose: Some(proto::Pose2 { x, y, theta }),
        sigma_xy: 0.05,
        sigma_theta: 0.05,
    })
}

fn robot(field: &str, id: &str, team: &str, pose: Option<proto::PoseWithSigma>) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: team.into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: pose,
        ignore_modeled_ball: false,
    }
}

/// The status of a failed call, asserting its code and that its message names `field`.
fn expect_error<T: std::fmt::Debug>(
    result: Result<T, locus_client::ClientError>,
    code: Code,
    field: &str,
) {
    match result {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), code, "{s:?}");
            assert!(
                s.message().contains(field),
                "message {:?} should name {field}",
                s.message()
            );
        }
        other => panic!("expected {code:?} naming {field}, got {other:?}"),
    }
}

/// The world without its timestamp, to compare before/after a rejected request.
async fn world_state(client: &mut LocusClient, field: &str) -> proto::World {
    let mut w = client.get_world(field, 0).await.expect("world");
    w.server_time_us = 0;
    w
}

#[tokio::test]
async fn default_field_serves_the_preset_map() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let fields = c.list_fields().await.unwrap();
    assert_eq!(fields.len(), 1);
    let f = c.get_field("default").await.unwrap();
    let map = f.map.unwrap();
    assert_eq!(map.preset, "four-legged-2005");
    assert_eq!(map.landmarks.len(), 4);
    assert_eq!(map.goals.len(), 2);
    let sky = map
        .landmarks
        .iter()
        .find(|l| l.id == "sky-blue-over-pink")
        .unwrap();
    let p = sky.position.unwrap();
    assert_eq!((p.x, p.y), (1.35, 1.95));
    assert_eq!(sky.top_color, proto::Color::SkyBlue as i32);
    let goal = &map.goals[0];
    assert_eq!(goal.left_post.unwrap().y, 0.4);
    assert_eq!(map.carpet.unwrap().x_max, 3.0);
    server.stop().await.unwrap();
}

/// Every preset the field crate defines is served as exactly that map, so the
/// simulator, the client's vision and the server agree on the field.
#[tokio::test]
async fn every_preset_is_served_as_the_field_crate_defines_it() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    for name in locus_field::presets::PRESET_NAMES {
        let id = format!("preset-{name}");
        c.create_field(&id, name, proto::BallFusionMode::PerceptRelations)
            .await
            .unwrap();
        let served = c.get_field(&id).await.unwrap().map.unwrap();
        let served = locus_proto::convert::map_from_proto(served).unwrap();
        assert_eq!(Some(served), locus_field::presets::preset(name), "{name}");
    }
    // The client's walled field of the preset's size is the preset's layout.
    let walled = locus_client::lines::walled_field(4.5, 2.5, Some(1.0));
    let mut preset = locus_proto::convert::map_to_proto(&locus_field::presets::middle_size_2001());
    preset.preset.clear();
    assert_eq!(walled, preset);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn two_robots_stream_frames_and_read_the_world() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let field = c
        .create_field(
            "lab",
            "four-legged-2005",
            proto::BallFusionMode::BeliefMerge,
        )
        .await
        .unwrap();
    assert_eq!(field.ball_fusion, proto::BallFusionMode::BeliefMerge as i32);
    let a = c
        .register_robot(&robot("lab", "a", "blue", start_pose(0.0, 0.0, 0.0)))
        .await
        .unwrap();
    assert_eq!(a.pose.unwrap().quality, proto::Quality::Good as i32);
    c.register_robot(&robot(
        "lab",
        "b",
        "blue",
        start_pose(-1.0, 0.5, std::f64::consts::FRAC_PI_2),
    ))
    .await
    .unwrap();
    c.register_robot(&robot("lab", "c", "red", None))
        .await
        .unwrap();

    let map = field.map.unwrap();
    let mut sa = c.open_frame_stream().await.unwrap();
    let mut sb = c.open_frame_stream().await.unwrap();
    for seq in 1..=30u64 {
        let mut fa = frame("lab", "a", seq);
        let pose = Pose {
            x: 0.01 * seq as f64,
            y: 0.0,
            theta: 0.0,
        };
        fa.ball = Some(ball_percept(&pose, 1.0, 0.3));
        fa.flags = map
            .landmarks
            .iter()
            .filter_map(|l| flag_percept(&pose, l))
            .take(2)
            .collect();
        sa.send(fa).await.unwrap();
        sb.send(frame("lab", "b", seq)).await.unwrap();
    }
    for seq in 1..=30u64 {
        let ea = sa.next_estimate().await.unwrap().expect("estimate for a");
        let eb = sb.next_estimate().await.unwrap().expect("estimate for b");
        assert_eq!(ea.sequence, seq);
        assert_eq!(eb.sequence, seq);
        assert_eq!(ea.robot_id, "a");
        assert!(ea.ball.is_some());
        let teammates: Vec<_> = ea.teammates.iter().map(|t| t.robot_id.as_str()).collect();
        assert_eq!(teammates, ["b"], "only same-team robots are teammates");
    }
    sa.finish();
    sb.finish();
    assert!(
        sa.next_estimate().await.unwrap().is_none(),
        "stream ends with OK"
    );

    let w = c.get_world("lab", 0).await.unwrap();
    let ids: Vec<_> = w.robots.iter().map(|r| r.robot_id.as_str()).collect();
    assert_eq!(ids, ["a", "b", "c"]);
    let ra = &w.robots[0];
    assert_eq!(ra.frames, 30);
    assert_eq!(ra.last_sequence, 30);
    let pa = ra.pose.unwrap().pose.unwrap();
    assert!((pa.x - 0.30).abs() < 0.05, "a drove 0.3 m along +x: {pa:?}");
    let pb = w.robots[1].pose.unwrap().pose.unwrap();
    assert!(
        (pb.y - 0.8).abs() < 0.05 && (pb.x + 1.0).abs() < 0.05,
        "b drove along +y: {pb:?}"
    );
    assert_eq!(
        w.robots[2].pose.unwrap().quality,
        proto::Quality::Unknown as i32
    );

    // Unary frames answer the same way.
    let e = c.push_frame(frame("lab", "c", 1)).await.unwrap();
    assert_eq!(e.sequence, 1);
    assert!(e.teammates.is_empty());

    // WatchWorld delivers states at the requested rate.
    let mut watch = c.watch_world("lab", 50.0, 0).await.unwrap();
    for _ in 0..3 {
        let w = watch.message().await.unwrap().expect("world state");
        assert_eq!(w.robots.len(), 3);
    }

    // Reset to a pose, then back to global localization; unregister.
    let r = c
        .reset_robot("lab", "a", start_pose(2.0, 1.0, 0.0))
        .await
        .unwrap();
    let reset = r.pose.unwrap().pose.unwrap();
    assert!(
        (reset.x - 2.0).abs() < 0.02 && (reset.y - 1.0).abs() < 0.02,
        "{reset:?}"
    );
    let r = c.reset_robot("lab", "a", None).await.unwrap();
    assert_eq!(r.pose.unwrap().quality, proto::Quality::Unknown as i32);
    c.unregister_robot("lab", "c").await.unwrap();
    assert_eq!(c.get_world("lab", 0).await.unwrap().robots.len(), 2);
    c.delete_field("lab").await.unwrap();
    expect_error(c.get_field("lab").await, Code::NotFound, "field_id");
    server.stop().await.unwrap();
}

#[tokio::test]
async fn every_validation_error_names_its_field_and_changes_nothing() {
    let mut config = ServerConfig::default();
    config.limits.max_robots_per_field = 3;
    config.limits.max_percepts_per_frame = 8;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    c.create_field(
        "lab",
        "four-legged-2005",
        proto::BallFusionMode::Unspecified,
    )
    .await
    .unwrap();
    c.register_robot(&robot("lab", "a", "blue", start_pose(0.0, 0.0, 0.0)))
        .await
        .unwrap();
    c.push_frame(frame("lab", "a", 1)).await.unwrap();
    let before = world_state(&mut c, "lab").await;

    let with = |f: &dyn Fn(&mut proto::Frame)| {
        let mut fr = frame("lab", "a", 2);
        f(&mut fr);
        fr
    };
    let ball = |d: f64| {
        Some(proto::BallPercept {
            bearing: 0.1,
            distance: d,
            distance_from_width: false,
        })
    };
    // Non-finite and out-of-range numbers.
    expect_error(
        c.push_frame(with(&|f| f.ball = ball(f64::NAN))).await,
        Code::InvalidArgument,
        "ball.distance",
    );
    expect_error(
        c.push_frame(with(&|f| f.ball = ball(f64::INFINITY))).await,
        Code::InvalidArgument,
        "ball.distance",
    );
    expect_error(
        c.push_frame(with(&|f| f.odometry.as_mut().unwrap().dx = f64::NAN))
            .await,
        Code::InvalidArgument,
        "odometry.dx",
    );
    expect_error(
        c.push_frame(with(&|f| f.odometry.as_mut().unwrap().dtheta = 4.0))
            .await,
        Code::InvalidArgument,
        "odometry.dtheta",
    );
    expect_error(
        c.push_frame(with(&|f| f.ball = ball(-1.0))).await,
        Code::InvalidArgument,
        "ball.distance",
    );
    expect_error(
        c.push_frame(with(&|f| {
            f.goals = vec![proto::GoalPercept {
                goal_id: "sky-blue-goal".into(),
                left_post_bearing: Some(7.0),
                right_post_bearing: None,
            }]
        }))
        .await,
        Code::InvalidArgument,
        "goals[0].left_post_bearing",
    );
    // Unknown ids.
    expect_error(
        c.push_frame(frame("nowhere", "a", 2)).await,
        Code::NotFound,
        "field_id",
    );
    expect_error(
        c.push_frame(frame("lab", "zz", 2)).await,
        Code::NotFound,
        "robot_id",
    );
    expect_error(
        c.push_frame(with(&|f| {
            f.flags = vec![proto::FlagPercept {
                landmark_id: "no-such-flag".into(),
                left_bearing: 0.2,
                right_bearing: 0.1,
                distance: None,
            }]
        }))
        .await,
        Code::InvalidArgument,
        "flags[0].landmark_id",
    );
    expect_error(
        c.push_frame(with(&|f| {
            f.goal_sighting = Some(proto::GoalSighting {
                goal_id: "blue-goal".into(),
                bearing: 0.0,
            })
        }))
        .await,
        Code::InvalidArgument,
        "goal_sighting.goal_id",
    );
    expect_error(
        c.push_frame(frame("", "a", 2)).await,
        Code::InvalidArgument,
        "field_id",
    );
    // A robot of another field: "a" lives on "lab", not on "default".
    expect_error(
        c.push_frame(frame("default", "a", 2)).await,
        Code::NotFound,
        "robot_id",
    );
    // A stale sequence number.
    expect_error(
        c.push_frame(frame("lab", "a", 1)).await,
        Code::InvalidArgument,
        "sequence",
    );
    // Too many percepts in one frame.
    expect_error(
        c.push_frame(with(&|f| {
            f.border_lines = vec![
                proto::LineSegment {
                    start: Some(proto::Vec2 { x: 1.0, y: 0.0 }),
                    end: Some(proto::Vec2 { x: 1.0, y: 1.0 }),
                };
                9
            ]
        }))
        .await,
        Code::InvalidArgument,
        "frame",
    );
    expect_error(
        c.push_frame(with(&|f| {
            f.border_lines = vec![proto::LineSegment {
                start: None,
                end: Some(proto::Vec2 { x: 1.0, y: 1.0 }),
            }]
        }))
        .await,
        Code::InvalidArgument,
        "border_lines[0].start",
    );
    // Duplicate registration, bad registration poses, duplicate fields, bad presets.
    expect_error(
        c.register_robot(&robot("lab", "a", "blue", None)).await,
        Code::AlreadyExists,
        "robot_id",
    );
    expect_error(
        c.register_robot(&robot("lab", "n", "", start_pose(f64::NAN, 0.0, 0.0)))
            .await,
        Code::InvalidArgument,
        "initial_pose.pose.x",
    );
    expect_error(
        c.register_robot(&robot("lab", "n", "", start_pose(0.0, 0.0, 9.0)))
            .await,
        Code::InvalidArgument,
        "initial_pose.pose.theta",
    );
    expect_error(
        c.register_robot(&robot("lab", "bad id!", "", None)).await,
        Code::InvalidArgument,
        "robot_id",
    );
    expect_error(
        c.register_robot(&robot("nowhere", "n", "", None)).await,
        Code::NotFound,
        "field_id",
    );
    expect_error(
        c.reset_robot("lab", "zz", None).await,
        Code::NotFound,
        "robot_id",
    );
    expect_error(
        c.create_field(
            "lab",
            "four-legged-2005",
            proto::BallFusionMode::Unspecified,
        )
        .await,
        Code::AlreadyExists,
        "field_id",
    );
    expect_error(
        c.create_field(
            "other",
            "no-such-preset",
            proto::BallFusionMode::Unspecified,
        )
        .await,
        Code::InvalidArgument,
        "preset",
    );
    let mut bad_map = c.get_field("default").await.unwrap().map.unwrap();
    bad_map.landmarks[1].radius = f64::NAN;
    expect_error(
        c.create_field_from(
            "other",
            Source::Map(bad_map),
            proto::BallFusionMode::Unspecified,
        )
        .await,
        Code::InvalidArgument,
        "map.landmarks[1].radius",
    );
    expect_error(
        c.get_world("lab", 1_000_000).await,
        Code::InvalidArgument,
        "particle_sample",
    );
    expect_error(
        c.watch_world("lab", 0.0, 0).await,
        Code::InvalidArgument,
        "rate_hz",
    );
    expect_error(
        c.watch_world("lab", f64::NAN, 0).await,
        Code::InvalidArgument,
        "rate_hz",
    );
    // So slow that 1/rate would overflow a Duration: rejected, not a panic.
    expect_error(
        c.watch_world("lab", 1e-300, 0).await,
        Code::InvalidArgument,
        "rate_hz",
    );

    // A stream that switches robots ends with INVALID_ARGUMENT; its good frame counted.
    c.register_robot(&robot("lab", "b", "blue", None))
        .await
        .unwrap();
    let mut s = c.open_frame_stream().await.unwrap();
    s.send(frame("lab", "b", 1)).await.unwrap();
    s.send(frame("lab", "a", 2)).await.unwrap();
    assert_eq!(s.next_estimate().await.unwrap().unwrap().sequence, 1);
    expect_error(s.next_estimate().await, Code::InvalidArgument, "robot_id");
    // An invalid frame on a stream ends it too, and changes nothing.
    let mut s = c.open_frame_stream().await.unwrap();
    s.send(with(&|f| f.ball = ball(f64::NAN))).await.unwrap();
    expect_error(
        s.next_estimate().await,
        Code::InvalidArgument,
        "ball.distance",
    );

    // Resource limits.
    c.register_robot(&robot("lab", "c", "", None))
        .await
        .unwrap();
    match c.register_robot(&robot("lab", "d", "", None)).await {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), Code::ResourceExhausted)
        }
        other => panic!("expected RESOURCE_EXHAUSTED, got {other:?}"),
    }
    c.unregister_robot("lab", "b").await.unwrap();
    c.unregister_robot("lab", "c").await.unwrap();

    // After all of that, robot a is exactly as it was.
    assert_eq!(world_state(&mut c, "lab").await, before);
    c.push_frame(frame("lab", "a", 2))
        .await
        .expect("the next good frame is accepted");
    server.stop().await.unwrap();
}

#[tokio::test]
async fn custom_maps_round_trip() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let mut map = c.get_field("default").await.unwrap().map.unwrap();
    map.preset.clear();
    map.landmarks.truncate(2);
    map.landmarks[0].id = "dock-a".into();
    let created = c
        .create_field_from(
            "warehouse",
            Source::Map(map.clone()),
            proto::BallFusionMode::Unspecified,
        )
        .await
        .unwrap();
    assert_eq!(created.map.as_ref(), Some(&map));
    assert_eq!(
        created.ball_fusion,
        proto::BallFusionMode::PerceptRelations as i32
    );
    assert_eq!(c.get_field("warehouse").await.unwrap().map, Some(map));
    server.stop().await.unwrap();
}

#[tokio::test]
async fn shutdown_ends_open_streams_within_the_grace_period() {
    let mut config = ServerConfig::default();
    config.limits.shutdown_grace_s = 2.0;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    c.register_robot(&robot("default", "a", "", None))
        .await
        .unwrap();
    let mut frames = c.open_frame_stream().await.unwrap();
    frames.exchange(frame("default", "a", 1)).await.unwrap();
    let mut watch = c.watch_world("default", 10.0, 0).await.unwrap();
    watch.message().await.unwrap().unwrap();

    let stopped = tokio::time::timeout(Duration::from_secs(10), server.stop()).await;
    assert!(stopped.is_ok(), "server stopped within its grace period");
    stopped.unwrap().unwrap();
    // Both streams are over: no hang, whatever the final status.
    let end = tokio::time::timeout(Duration::from_secs(5), async {
        while let Ok(Some(_)) = frames.next_estimate().await {}
        while let Ok(Some(_)) = watch.message().await {}
    })
    .await;
    assert!(end.is_ok(), "open streams ended");
}

#[tokio::test]
async fn deleting_a_field_ends_its_watchers_with_not_found() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    c.create_field(
        "tmp",
        "middle-size-2001",
        proto::BallFusionMode::Unspecified,
    )
    .await
    .unwrap();
    let mut watch = c.watch_world("tmp", 20.0, 0).await.unwrap();
    watch.message().await.unwrap().unwrap();
    c.delete_field("tmp").await.unwrap();
    let status = loop {
        match watch.message().await {
            Ok(Some(_)) => continue,
            Ok(None) => panic!("watch ended with OK, expected NOT_FOUND"),
            Err(s) => break s,
        }
    };
    assert_eq!(status.code(), Code::NotFound);
    server.stop().await.unwrap();
}
