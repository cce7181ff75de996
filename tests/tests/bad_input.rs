//! The bad-input matrix of issue 13's "Why", end to end against the real server on
//! 127.0.0.1:0: every case gets its documented status and none corrupts state.

use locus_client::frames::{Pose, ball_percept, flag_percept};
use locus_client::proto::{self, create_field_request::Source};
use locus_client::{LocusClient, RobotSpec};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use tonic::Code;

fn robot(field: &str, id: &str, pose: Option<(f64, f64, f64)>) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: String::new(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: pose.map(|(x, y, theta)| proto::PoseWithSigma {
            pose: Some(proto::Pose2 { x, y, theta }),
            sigma_xy: 0.05,
            sigma_theta: 0.05,
        }),
        ignore_modeled_ball: false,
    }
}

/// A frame of a robot standing at `pose` that sees the ball at `ball` and two flags.
fn seeing_ball(
    map: &proto::FieldMap,
    robot_id: &str,
    sequence: u64,
    capture_time_us: u64,
    pose: &Pose,
    ball: (f64, f64),
) -> proto::Frame {
    proto::Frame {
        field_id: "lab".into(),
        robot_id: robot_id.into(),
        sequence,
        capture_time_us,
        odometry: Some(proto::Odometry::default()),
        ball: Some(ball_percept(pose, ball.0, ball.1)),
        flags: map
            .landmarks
            .iter()
            .filter_map(|l| flag_percept(pose, l))
            .take(2)
            .collect(),
        ..Default::default()
    }
}

/// `n` frames of robot "a" at the origin seeing the ball at `ball`; the shared ball's
/// position in the last answer.
async fn push_seeing(
    c: &mut LocusClient,
    map: &proto::FieldMap,
    seq: &mut u64,
    n: usize,
    ball: (f64, f64),
) -> (f64, f64) {
    let at = Pose {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };
    let mut last = None;
    for _ in 0..n {
        *seq += 1;
        let frame = seeing_ball(map, "a", *seq, *seq * 33_333, &at, ball);
        last = Some(c.push_frame(frame).await.unwrap());
    }
    ball_position(last.as_ref().expect("n > 0"))
}

fn ball_position(e: &proto::Estimate) -> (f64, f64) {
    let p = e
        .ball
        .as_ref()
        .and_then(|b| b.position)
        .expect("ball position");
    (p.x, p.y)
}

fn status_of<T: std::fmt::Debug>(result: Result<T, locus_client::ClientError>) -> tonic::Status {
    match result {
        Err(locus_client::ClientError::Status(s)) => s,
        other => panic!("expected an error status, got {other:?}"),
    }
}

async fn lab(client: &mut LocusClient) -> proto::FieldMap {
    client
        .create_field(
            "lab",
            "four-legged-2005",
            proto::BallFusionMode::PerceptRelations,
        )
        .await
        .unwrap()
        .map
        .unwrap()
}

/// Issue 13: one frame with capture_time_us 1e17 froze the shared ball for every
/// robot (all later frames were "too old" behind it).
#[tokio::test]
async fn a_frame_from_the_far_future_does_not_freeze_the_ball() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let map = lab(&mut c).await;
    c.register_robot(&robot("lab", "a", Some((0.0, 0.0, 0.0))))
        .await
        .unwrap();
    c.register_robot(&robot("lab", "liar", None)).await.unwrap();
    let at = Pose {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };
    let first = (1.0, 0.3);
    let mut seq = 0;
    let (x, y) = push_seeing(&mut c, &map, &mut seq, 20, first).await;
    assert!(
        (x - first.0).abs() < 0.2 && (y - first.1).abs() < 0.2,
        "({x}, {y})"
    );

    // The liar's clock is 3 × 10^9 years ahead.
    c.push_frame(seeing_ball(
        &map,
        "liar",
        1,
        100_000_000_000_000_000,
        &at,
        first,
    ))
    .await
    .expect("a frame with a far-future capture time is accepted");

    // The ball is kicked elsewhere; robot a's frames must still move it.
    let second = (-1.0, -0.5);
    let (x, y) = push_seeing(&mut c, &map, &mut seq, 40, second).await;
    assert!(
        (x - second.0).abs() < 0.3 && (y - second.1).abs() < 0.3,
        "the ball follows robot a after the far-future frame: ({x}, {y})"
    );
    server.stop().await.unwrap();
}

/// Sends `message` (of any type) to `method` of the Localization service, as the
/// request of a unary call; the server reads it as that method's request.
async fn raw_unary<M: prost::Message + Default + Send + Sync + 'static>(
    server: &TestServer,
    method: &'static str,
    message: M,
) -> tonic::Status {
    let channel = tonic::transport::Endpoint::from_shared(server.url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel).max_encoding_message_size(64 << 20);
    grpc.ready().await.unwrap();
    let codec = tonic_prost::ProstCodec::<M, proto::Estimate>::default();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(method);
    grpc.unary(tonic::Request::new(message), path, codec)
        .await
        .expect_err("the server refuses the request")
}

#[tokio::test]
async fn push_frame_oversize_and_undecodable_answer_the_documented_codes() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    c.register_robot(&robot("default", "a", None))
        .await
        .unwrap();
    // Over the 4 MiB limit: RESOURCE_EXHAUSTED (tonic says OUT_OF_RANGE).
    let mut huge = proto::Frame {
        field_id: "default".into(),
        robot_id: "a".into(),
        sequence: 1,
        ..Default::default()
    };
    huge.flags.push(proto::FlagPercept {
        landmark_id: "x".repeat(5 << 20),
        ..Default::default()
    });
    let s = raw_unary(&server, "/locus.v1.Localization/PushFrame", huge).await;
    assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
    assert!(s.message().starts_with("request: too large"), "{s:?}");
    // An Odometry's doubles where a Frame has its strings: undecodable as a Frame.
    let odometry = proto::Odometry {
        dx: 1.0,
        dy: 2.0,
        dtheta: 0.5,
    };
    let s = raw_unary(&server, "/locus.v1.Localization/PushFrame", odometry).await;
    assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
    assert!(
        s.message().starts_with("request: could not be decoded"),
        "{s:?}"
    );
    // Nothing happened to robot a.
    let world = c.get_world("default", 0).await.unwrap();
    assert_eq!(world.robots[0].frames, 0);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn a_megabyte_id_is_echoed_only_as_a_short_prefix() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    c.register_robot(&robot("default", "a", None))
        .await
        .unwrap();
    let frame = proto::Frame {
        field_id: "default".into(),
        robot_id: "a".into(),
        sequence: 1,
        flags: vec![proto::FlagPercept {
            landmark_id: "y".repeat(1 << 20),
            left_bearing: 0.1,
            right_bearing: 0.0,
            distance: None,
        }],
        ..Default::default()
    };
    let s = status_of(c.push_frame(frame).await);
    assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
    assert!(s.message().starts_with("flags[0].landmark_id"), "{s:?}");
    assert!(
        s.message().contains(&format!("{}…", "y".repeat(64))),
        "{s:?}"
    );
    assert!(s.message().len() < 200, "{} bytes", s.message().len());
    // A huge preset name and a stream switching to a huge robot id: short too.
    let s = status_of(
        c.create_field(
            "x",
            &"p".repeat(100_000),
            proto::BallFusionMode::Unspecified,
        )
        .await,
    );
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(s.message().len() < 300, "{} bytes", s.message().len());
    server.stop().await.unwrap();
}

#[tokio::test]
async fn deleting_a_field_ends_its_idle_streams_and_slow_watchers_at_once() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let map = lab(&mut c).await;
    c.register_robot(&robot("lab", "a", Some((0.0, 0.0, 0.0))))
        .await
        .unwrap();
    let mut frames = c.open_frame_stream().await.unwrap();
    let at = Pose {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };
    frames
        .exchange(seeing_ball(&map, "a", 1, 1, &at, (1.0, 0.0)))
        .await
        .unwrap();
    // One state every 100 s: without the deletion it would not speak again.
    let mut watch = c.watch_world("lab", 0.01, 0).await.unwrap();
    watch.message().await.unwrap().unwrap();
    c.delete_field("lab").await.unwrap();
    let limit = std::time::Duration::from_secs(2);
    let stream_end = tokio::time::timeout(limit, frames.next_estimate())
        .await
        .expect("the idle frame stream ends at once");
    let s = status_of(stream_end);
    assert_eq!(s.code(), Code::NotFound, "{s:?}");
    assert!(s.message().contains("deleted"), "{s:?}");
    let watch_end = tokio::time::timeout(limit, watch.message())
        .await
        .expect("the watcher ends at once");
    assert_eq!(watch_end.unwrap_err().code(), Code::NotFound);
    server.stop().await.unwrap();
}

fn small_map() -> proto::FieldMap {
    proto::FieldMap {
        carpet: Some(proto::Rect {
            x_min: -2.0,
            x_max: 2.0,
            y_min: -1.5,
            y_max: 1.5,
        }),
        field_lines: Some(proto::Rect {
            x_min: -1.8,
            x_max: 1.8,
            y_min: -1.3,
            y_max: 1.3,
        }),
        ball_radius: 0.04,
        ..Default::default()
    }
}

#[tokio::test]
async fn degenerate_maps_are_invalid_argument_naming_the_field() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let preset = c.get_field("default").await.unwrap().map.unwrap();
    let mut cases: Vec<(proto::FieldMap, &str)> = Vec::new();
    let mut m = small_map();
    m.carpet.as_mut().unwrap().x_max = -2.0 + 5e-324;
    cases.push((m, "map.carpet"));
    let mut m = small_map();
    m.carpet.as_mut().unwrap().y_max = -1.5 + 0.49;
    cases.push((m, "map.carpet"));
    let mut m = small_map();
    let mut landmark = preset.landmarks[0].clone();
    landmark.position = Some(proto::Vec2 { x: 30.0, y: 0.0 });
    m.landmarks.push(landmark);
    cases.push((m, "map.landmarks[0].position"));
    let goal = |id: &str, left: (f64, f64), right: (f64, f64)| {
        let mut g = preset.goals[0].clone();
        g.id = id.into();
        g.left_post = Some(proto::Vec2 {
            x: left.0,
            y: left.1,
        });
        g.right_post = Some(proto::Vec2 {
            x: right.0,
            y: right.1,
        });
        g
    };
    let mut m = small_map();
    m.goals.push(goal("g", (2.5, 0.3), (2.5, -0.3)));
    cases.push((m, "map.goals[0].left_post"));
    let mut m = small_map();
    m.goals.push(goal("g1", (1.9, 0.3), (1.9, -0.3)));
    m.goals.push(goal("g2", (1.9, -0.3), (1.5, -0.3)));
    cases.push((m, "map.goals[1]"));
    for (map, field) in cases {
        let s = status_of(
            c.create_field_from("bad", Source::Map(map), proto::BallFusionMode::Unspecified)
                .await,
        );
        assert_eq!(s.code(), Code::InvalidArgument, "{field}: {s:?}");
        assert!(s.message().starts_with(field), "{field}: {s:?}");
    }
    assert_eq!(
        c.list_fields().await.unwrap().len(),
        1,
        "no field was created"
    );
    // The small map itself is fine.
    c.create_field_from(
        "ok",
        Source::Map(small_map()),
        proto::BallFusionMode::Unspecified,
    )
    .await
    .unwrap();
    server.stop().await.unwrap();
}

#[tokio::test]
async fn a_border_line_robot_on_a_field_without_walls_is_failed_precondition() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    for kind in [
        proto::LocalizerKind::BorderKalman,
        proto::LocalizerKind::BorderFixedGain,
    ] {
        let mut spec = robot("default", "border", None);
        spec.localizer = kind;
        let s = status_of(c.register_robot(&spec).await);
        assert_eq!(s.code(), Code::FailedPrecondition, "{kind:?}: {s:?}");
    }
    assert!(c.get_world("default", 0).await.unwrap().robots.is_empty());
    // A walled field takes it.
    c.create_field(
        "walled",
        "middle-size-2001",
        proto::BallFusionMode::Unspecified,
    )
    .await
    .unwrap();
    let mut spec = robot("walled", "border", None);
    spec.localizer = proto::LocalizerKind::BorderKalman;
    c.register_robot(&spec).await.unwrap();
    server.stop().await.unwrap();
}
