//! A robot's session rules through the real gRPC API: reboots (a new boot id, or
//! sequence 1 again), clock resets, frames far ahead refused without locking the robot
//! out, ResetRobot restarting the ordering, streams that answer a refused frame and go
//! on, and frames that cannot be read ending a stream with an error, never with OK.

use locus_client::proto;
use locus_client::proto::localization_client::LocalizationClient;
use locus_client::{LocusClient, RobotSpec};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

const FIELD: &str = "default";

fn frame(robot: &str, sequence: u64, capture_time_us: u64, boot_id: u64) -> proto::Frame {
    proto::Frame {
        field_id: FIELD.into(),
        robot_id: robot.into(),
        sequence,
        capture_time_us,
        boot_id,
        odometry: Some(proto::Odometry {
            dx: 0.01,
            dy: 0.0,
            dtheta: 0.0,
        }),
        ..Default::default()
    }
}

async fn register(c: &mut LocusClient, robot: &str) {
    c.register_robot(&RobotSpec {
        field_id: FIELD.into(),
        robot_id: robot.into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: Some(proto::PoseWithSigma {
            pose: Some(proto::Pose2 {
                x: -1.0,
                y: 0.0,
                theta: 0.0,
            }),
            sigma_xy: 0.05,
            sigma_theta: 0.05,
        }),
        ignore_modeled_ball: false,
    })
    .await
    .expect("register");
}

fn code_of<T>(r: Result<T, locus_client::ClientError>) -> Option<Code> {
    match r {
        Err(locus_client::ClientError::Status(s)) => Some(s.code()),
        _ => None,
    }
}

fn x_of(e: &proto::Estimate) -> f64 {
    e.pose
        .as_ref()
        .and_then(|p| p.pose.as_ref())
        .map_or(f64::NAN, |p| p.x)
}

#[tokio::test]
async fn reboots_and_clock_resets_are_accepted_and_no_frame_locks_a_robot_out() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    register(&mut c, "r1").await;
    // Twenty frames on a Unix-time clock, boot 7.
    let t0 = 1_700_000_000_000_000u64;
    let mut last = None;
    for k in 1..=20 {
        last = Some(
            c.push_frame(frame("r1", k, t0 + k * 33_333, 7))
                .await
                .unwrap(),
        );
    }
    let before = x_of(&last.unwrap());
    assert!((before - (-1.0 + 20.0 * 0.01)).abs() < 0.05, "x {before}");

    // A late frame and a repeated sequence are refused and change nothing.
    assert_eq!(
        code_of(c.push_frame(frame("r1", 20, t0 + 21 * 33_333, 7)).await),
        Some(Code::InvalidArgument)
    );
    // A frame far ahead is refused and does not become the reference: the next
    // ordinary frame is still accepted.
    assert_eq!(
        code_of(
            c.push_frame(frame("r1", u64::MAX, t0 + 21 * 33_333, 7))
                .await
        ),
        Some(Code::InvalidArgument)
    );
    assert_eq!(
        code_of(c.push_frame(frame("r1", 21, t0 + 7_200_000_000, 7)).await),
        Some(Code::InvalidArgument)
    );
    let e = c
        .push_frame(frame("r1", 21, t0 + 21 * 33_333, 7))
        .await
        .unwrap();
    assert_eq!(e.sequence, 21);

    // The robot reboots: sequence 1 again, its clock now counts from boot, no boot id.
    let e = c.push_frame(frame("r1", 1, 5_000, 0)).await.unwrap();
    assert_eq!(e.sequence, 1);
    assert!(
        (x_of(&e) - before).abs() < 0.1,
        "the pose belief is kept: {} vs {before}",
        x_of(&e)
    );
    let e = c.push_frame(frame("r1", 2, 38_333, 0)).await.unwrap();
    assert_eq!(e.sequence, 2);

    // A new boot id: accepted whatever its sequence and time.
    let e = c.push_frame(frame("r1", 500, 1_000, 8)).await.unwrap();
    assert_eq!(e.sequence, 500);
    // The clock is switched back by more than a minute, sequence going on: a clock
    // reset, accepted.
    c.push_frame(frame("r1", 501, 200_000_000, 8))
        .await
        .unwrap();
    let e = c.push_frame(frame("r1", 502, 1_000, 8)).await.unwrap();
    assert_eq!(e.sequence, 502);
    // A frame with a new boot id may carry any sequence, 2⁶⁴ − 1 included; the robot's
    // own frames after it (no boot id, its own count) are not locked out.
    let e = c.push_frame(frame("r1", u64::MAX, 2_000, 9)).await.unwrap();
    assert_eq!(e.sequence, u64::MAX);
    let e = c.push_frame(frame("r1", 503, 35_333, 0)).await.unwrap();
    assert_eq!(e.sequence, 503);
    // One frame ahead within the allowed step (a bad sequence from a client that sends
    // no boot id) becomes the reference; the robot's own next frames are refused as
    // stale, but three in a row, in order among themselves, overtake it.
    let e = c
        .push_frame(frame("r1", 503 + 500_000, 68_666, 0))
        .await
        .unwrap();
    assert_eq!(e.sequence, 503 + 500_000);
    for k in 1..=2u64 {
        let e = c
            .push_frame(frame("r1", 503 + k, 68_666 + k * 33_333, 0))
            .await
            .unwrap_err()
            .to_string();
        assert!(e.contains("sequence"), "{e}");
    }
    let e = c
        .push_frame(frame("r1", 506, 68_666 + 3 * 33_333, 0))
        .await
        .unwrap();
    assert_eq!(e.sequence, 506, "the robot's own count is back");
    let e = c
        .push_frame(frame("r1", 507, 68_666 + 4 * 33_333, 0))
        .await
        .unwrap();
    assert_eq!(e.sequence, 507);

    // ResetRobot restarts the ordering: a smaller sequence and time are accepted.
    c.reset_robot(FIELD, "r1", None).await.unwrap();
    let e = c.push_frame(frame("r1", 10, 100, 8)).await.unwrap();
    assert_eq!(e.sequence, 10);
    server.stop().await.unwrap();
}

/// A frame stream on a raw tonic client (to set stream metadata and send what the
/// typed client would not), with `locus-invalid-frames` set to `on_invalid` if given.
async fn open_stream(
    server: &TestServer,
    on_invalid: Option<&str>,
) -> Result<
    (
        mpsc::Sender<proto::Frame>,
        tonic::Streaming<proto::Estimate>,
    ),
    tonic::Status,
> {
    let mut client = LocalizationClient::connect(server.url())
        .await
        .expect("connect");
    let (tx, rx) = mpsc::channel(8);
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    if let Some(v) = on_invalid {
        request
            .metadata_mut()
            .insert("locus-invalid-frames", v.parse().unwrap());
    }
    let estimates = client.stream_frames(request).await?.into_inner();
    Ok((tx, estimates))
}

#[tokio::test]
async fn a_stream_opened_to_answer_invalid_frames_goes_on_after_one() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    register(&mut c, "r2").await;
    let (tx, mut estimates) = open_stream(&server, Some("answer")).await.unwrap();

    tx.send(frame("r2", 1, 33_333, 0)).await.unwrap();
    let good = estimates.next().await.unwrap().unwrap();
    assert!(good.rejected.is_none() && good.pose.is_some());

    let mut bad = frame("r2", 2, 66_666, 0);
    bad.ball = Some(proto::BallPercept {
        bearing: 0.1,
        distance: f64::NAN,
        distance_from_width: false,
    });
    tx.send(bad).await.unwrap();
    let refused = estimates.next().await.unwrap().unwrap();
    let why = refused
        .rejected
        .expect("the refused frame is answered with why");
    assert_eq!(why.code, Code::InvalidArgument as i32);
    assert!(why.message.contains("ball.distance"), "{}", why.message);
    assert_eq!(refused.sequence, 2);
    assert!(refused.pose.is_none());

    // The stream goes on, and the refused frame changed nothing: sequence 2 is free.
    tx.send(frame("r2", 2, 66_666, 0)).await.unwrap();
    let next = estimates.next().await.unwrap().unwrap();
    assert!(next.rejected.is_none());
    assert_eq!(next.sequence, 2);
    drop(tx);
    assert!(
        estimates.next().await.is_none(),
        "the stream ends when the client does"
    );
    server.stop().await.unwrap();
}

/// The typed client's lenient stream does the same: one bad frame is answered with why,
/// and the stream goes on.
#[tokio::test]
async fn the_client_library_opens_a_stream_that_survives_a_bad_frame() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    register(&mut c, "r4").await;
    let mut s = c.open_lenient_frame_stream_for(FIELD).await.unwrap();
    assert!(
        s.exchange(frame("r4", 1, 33_333, 0))
            .await
            .unwrap()
            .rejected
            .is_none()
    );
    let mut bad = frame("r4", 2, 66_666, 0);
    bad.odometry = Some(proto::Odometry {
        dx: f64::INFINITY,
        ..Default::default()
    });
    let refused = s.exchange(bad).await.unwrap();
    let why = refused.rejected.expect("answered with why");
    assert_eq!(why.code, Code::InvalidArgument as i32);
    assert!(why.message.contains("odometry.dx"), "{}", why.message);
    let next = s.exchange(frame("r4", 2, 66_666, 0)).await.unwrap();
    assert!(next.rejected.is_none());
    assert_eq!(next.sequence, 2);
    // The strict stream of the same library ends at a bad frame instead.
    let mut strict = c.open_frame_stream_for(FIELD).await.unwrap();
    let e = strict
        .exchange(frame("r4", 2, 99_999, 0))
        .await
        .unwrap_err();
    assert!(e.to_string().contains("sequence"), "{e}");
    server.stop().await.unwrap();
}

#[tokio::test]
async fn strict_streams_end_with_the_error_and_oversize_frames_never_end_with_ok() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    register(&mut c, "r3").await;

    // Strict (the default): a refused frame ends the stream with its status.
    let (tx, mut estimates) = open_stream(&server, None).await.unwrap();
    tx.send(frame("r3", 1, 33_333, 0)).await.unwrap();
    estimates.next().await.unwrap().unwrap();
    tx.send(frame("r3", 1, 66_666, 0)).await.unwrap();
    let status = estimates.next().await.unwrap().unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().starts_with("sequence:"),
        "{}",
        status.message()
    );

    // A frame over the 4 MiB message limit: RESOURCE_EXHAUSTED, not OK.
    let (tx, mut estimates) = open_stream(&server, None).await.unwrap();
    let mut huge = frame("r3", 2, 99_999, 0);
    huge.flags.push(proto::FlagPercept {
        landmark_id: "x".repeat(5 << 20),
        left_bearing: 0.1,
        right_bearing: 0.0,
        distance: None,
    });
    tx.send(huge).await.unwrap();
    let end = estimates
        .next()
        .await
        .expect("the stream ends with a status");
    let status = end.expect_err("never an Estimate");
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");

    // An unknown header value is refused at once.
    let status = open_stream(&server, Some("sometimes")).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    server.stop().await.unwrap();
}
