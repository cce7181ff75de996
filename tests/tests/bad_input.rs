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
    let mut last = None;
    for _ in 0..20 {
        seq += 1;
        last = Some(
            c.push_frame(seeing_ball(&map, "a", seq, seq * 33_333, &at, first))
                .await
                .unwrap(),
        );
    }
    let (x, y) = ball_position(last.as_ref().unwrap());
    assert!((x - first.0).abs() < 0.2 && (y - first.1).abs() < 0.2, "({x}, {y})");

    // The liar's clock is 3 × 10^9 years ahead.
    c.push_frame(seeing_ball(&map, "liar", 1, 100_000_000_000_000_000, &at, first))
        .await
        .expect("a frame with a far-future capture time is accepted");

    // The ball is kicked elsewhere; robot a's frames must still move it.
    let second = (-1.0, -0.5);
    for _ in 0..40 {
        seq += 1;
        last = Some(
            c.push_frame(seeing_ball(&map, "a", seq, seq * 33_333, &at, second))
                .await
                .unwrap(),
        );
    }
    let (x, y) = ball_position(last.as_ref().unwrap());
    assert!(
        (x - second.0).abs() < 0.3 && (y - second.1).abs() < 0.3,
        "the ball follows robot a after the far-future frame: ({x}, {y})"
    );
    server.stop().await.unwrap();
}
