//! Overload is explicit (issue 12, item 4), against the real server on 127.0.0.1:0: a
//! field whose frame queue is full answers a frame at once with RESOURCE_EXHAUSTED —
//! PushFrame with that status, a strict stream ends with it, a lenient stream answers
//! a rejected Estimate and goes on — and every frame that was accepted is answered in
//! order with its own sequence.
//!
//! The queue is made tiny (one frame) with one compute thread, and many robots send
//! at once; rounds repeat until frames were shed (bounded), since how many wait
//! together depends on scheduling.
//!
//! Each test overloads a field of its own (the metrics recorder is process-wide and
//! labels by field), then scrapes `/metrics`: `locus_frames_shed_total` equals the
//! RESOURCE_EXHAUSTED answers its clients got, and `locus_frame_queue_depth` is there
//! and never above the queue's capacity.

use futures::future::join_all;
use locus_client::proto;
use locus_client::proto::localization_client::LocalizationClient;
use locus_client::{LocusClient, RobotSpec};
use locus_server::config::ServerConfig;
use locus_tests::prometheus::{scrape, value};
use locus_tests::{TestServer, step_frame};
use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

const ROBOTS: usize = 32;
/// Most rounds (of one frame per robot) before a test gives up on seeing a shed frame.
const MAX_ROUNDS: u64 = 60;

/// `limits.frame_queue_per_field` of the overloaded servers.
const QUEUE: usize = 1;

fn tiny_queue() -> ServerConfig {
    let mut config = ServerConfig::default();
    config.limits.frame_queue_per_field = QUEUE;
    config.limits.compute_threads = 1;
    config.limits.requests_per_s_per_peer = 1e6;
    config.limits.request_burst_per_peer = 1_000_000;
    config
}

fn robot_id(i: usize) -> String {
    format!("r{i}")
}

/// Creates `field` and registers the robots on it.
async fn register_all(c: &mut LocusClient, field: &str) {
    c.create_field(
        field,
        "four-legged-2005",
        proto::BallFusionMode::PerceptRelations,
    )
    .await
    .expect("create the field");
    for i in 0..ROBOTS {
        c.register_robot(&RobotSpec {
            field_id: field.into(),
            robot_id: robot_id(i),
            team: String::new(),
            localizer: proto::LocalizerKind::Mcl,
            initial_pose: None,
            ignore_modeled_ball: false,
        })
        .await
        .expect("register");
    }
}

/// Checks the field's overload metrics against the frames its clients saw shed, and
/// applied (`None`: not counted by the test).
async fn check_metrics(server: &TestServer, field: &str, shed: usize, applied: Option<usize>) {
    let m = scrape(server.http_addr.expect("http side")).await;
    assert_eq!(
        value(&m, "locus_frames_shed_total", &[("field", field)]),
        Some(shed as f64),
        "one shed count per RESOURCE_EXHAUSTED answer"
    );
    let frames = |code: &str| {
        value(
            &m,
            "locus_frames_total",
            &[("code", code), ("field", field)],
        )
    };
    assert_eq!(frames("resource_exhausted"), Some(shed as f64));
    if let Some(applied) = applied {
        assert_eq!(frames("ok"), Some(applied as f64));
    }
    let depth = value(&m, "locus_frame_queue_depth", &[("field", field)])
        .expect("the queue depth gauge of an overloaded field");
    println!("{field}: {shed} shed, queue depth now {depth}");
    assert!(
        (0.0..=QUEUE as f64).contains(&depth),
        "queue depth {depth} within the capacity {QUEUE}"
    );
}

/// True when `message` is the full-queue refusal (it names the limit).
fn names_the_queue_limit(message: &str) -> bool {
    message.contains("limits.frame_queue_per_field")
}

#[tokio::test]
async fn push_frames_past_a_full_queue_are_refused_at_once_with_resource_exhausted() {
    const FIELD: &str = "overload-push";
    let server = TestServer::start_with_http(tiny_queue()).await;
    let mut c = server.client().await;
    register_all(&mut c, FIELD).await;
    let mut clients = Vec::new();
    for _ in 0..4 {
        clients.push(server.client().await);
    }
    let (mut applied, mut shed) = (0, 0);
    for round in 1..=MAX_ROUNDS {
        let calls = (0..ROBOTS).map(|i| {
            let mut client = clients[i % clients.len()].clone();
            async move {
                let r = client
                    .push_frame(step_frame(FIELD, &robot_id(i), round))
                    .await;
                (i, r)
            }
        });
        for (i, result) in join_all(calls).await {
            match result {
                Ok(estimate) => {
                    assert_eq!(estimate.robot_id, robot_id(i));
                    assert_eq!(estimate.sequence, round, "answered with its own sequence");
                    applied += 1;
                }
                Err(locus_client::ClientError::Status(s)) => {
                    assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
                    assert!(names_the_queue_limit(s.message()), "{}", s.message());
                    shed += 1;
                }
                Err(e) => panic!("robot {i}, round {round}: {e}"),
            }
        }
        if shed > 0 && applied > 0 {
            break;
        }
    }
    assert!(shed > 0, "no frame was shed in {MAX_ROUNDS} rounds");
    assert!(applied > 0, "no frame was applied");
    check_metrics(&server, FIELD, shed, Some(applied)).await;
    // A shed frame changed nothing: the robot's next sequence is still free.
    let e = c
        .push_frame(step_frame(FIELD, &robot_id(0), MAX_ROUNDS + 1))
        .await
        .expect("a lone frame is applied");
    assert_eq!(e.sequence, MAX_ROUNDS + 1);
    server.stop().await.unwrap();
}

/// A raw frame stream with `locus-invalid-frames` set to `on_invalid` if given.
async fn open_stream(
    server: &TestServer,
    on_invalid: Option<&str>,
) -> (
    mpsc::Sender<proto::Frame>,
    tonic::Streaming<proto::Estimate>,
) {
    let mut client = LocalizationClient::connect(server.url())
        .await
        .expect("connect");
    let (tx, rx) = mpsc::channel(4);
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    if let Some(v) = on_invalid {
        request
            .metadata_mut()
            .insert("locus-invalid-frames", v.parse().unwrap());
    }
    let estimates = client
        .stream_frames(request)
        .await
        .expect("open the stream")
        .into_inner();
    (tx, estimates)
}

#[tokio::test]
async fn lenient_streams_answer_shed_frames_with_a_rejection_and_go_on_in_order() {
    const FIELD: &str = "overload-lenient";
    let server = TestServer::start_with_http(tiny_queue()).await;
    let mut c = server.client().await;
    register_all(&mut c, FIELD).await;
    let mut streams = Vec::new();
    for _ in 0..ROBOTS {
        streams.push(open_stream(&server, Some("answer")).await);
    }
    // Each robot sends in lockstep until it has seen a shed frame and an applied
    // frame after it (or the rounds run out); returns (applied, shed).
    let robots = streams
        .into_iter()
        .enumerate()
        .map(|(i, (tx, mut estimates))| async move {
            let (mut applied, mut shed, mut applied_after_shed) = (0, 0, false);
            for sequence in 1..=MAX_ROUNDS {
                tx.send(step_frame(FIELD, &robot_id(i), sequence))
                    .await
                    .unwrap();
                let e = estimates
                    .next()
                    .await
                    .expect("one answer per frame")
                    .expect("a lenient stream does not end");
                assert_eq!(e.robot_id, robot_id(i));
                assert_eq!(e.sequence, sequence, "answers come in order");
                match e.rejected {
                    None => {
                        assert!(e.pose.is_some());
                        applied += 1;
                        applied_after_shed |= shed > 0;
                    }
                    Some(why) => {
                        assert_eq!(why.code, Code::ResourceExhausted as i32, "{}", why.message);
                        assert!(names_the_queue_limit(&why.message), "{}", why.message);
                        assert_eq!(
                            why.retry_pushback_ms, 20,
                            "a lenient stream says when to retry"
                        );
                        shed += 1;
                    }
                }
                if applied_after_shed {
                    break;
                }
            }
            drop(tx);
            assert!(
                estimates.next().await.is_none(),
                "ends when the client does"
            );
            (applied, shed)
        });
    let results = join_all(robots).await;
    let shed: usize = results.iter().map(|r| r.1).sum();
    let applied: usize = results.iter().map(|r| r.0).sum();
    assert!(shed > 0, "no frame was shed: {results:?}");
    assert!(applied > 0, "no frame was applied: {results:?}");
    check_metrics(&server, FIELD, shed, Some(applied)).await;
    server.stop().await.unwrap();
}

#[tokio::test]
async fn strict_streams_end_with_resource_exhausted_when_their_frame_is_shed() {
    const FIELD: &str = "overload-strict";
    let server = TestServer::start_with_http(tiny_queue()).await;
    let mut c = server.client().await;
    register_all(&mut c, FIELD).await;
    let mut streams = Vec::new();
    for _ in 0..ROBOTS {
        streams.push(open_stream(&server, None).await);
    }
    // Each robot sends in lockstep until its stream ends; returns how it ended (None:
    // the rounds ran out with every frame applied).
    let robots = streams
        .into_iter()
        .enumerate()
        .map(|(i, (tx, mut estimates))| async move {
            for sequence in 1..=MAX_ROUNDS {
                tx.send(step_frame(FIELD, &robot_id(i), sequence))
                    .await
                    .unwrap();
                match estimates.next().await.expect("an answer or the end") {
                    Ok(e) => {
                        assert_eq!(e.sequence, sequence, "answers come in order");
                        assert!(
                            e.rejected.is_none(),
                            "a strict stream does not answer refusals"
                        );
                    }
                    Err(status) => {
                        assert!(
                            estimates.next().await.is_none(),
                            "the error ends the stream"
                        );
                        return Some(status);
                    }
                }
            }
            None
        });
    let ends: Vec<tonic::Status> = join_all(robots).await.into_iter().flatten().collect();
    assert!(!ends.is_empty(), "no stream had a frame shed");
    for status in &ends {
        assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
        assert!(
            names_the_queue_limit(status.message()),
            "{}",
            status.message()
        );
    }
    // Every stream that ended had exactly one frame shed; the others none.
    check_metrics(&server, FIELD, ends.len(), None).await;
    server.stop().await.unwrap();
}
