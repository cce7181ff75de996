//! The HTTP side against a real server: `/metrics` scraped after known traffic and
//! parsed as Prometheus text, the monitor's JSON API and feed, and the probes
//! `/healthz` and `/readyz` through a draining shutdown.
//!
//! The metrics recorder is process-wide, so only `metrics_count_what_was_sent` sends
//! frames or opens streams in this test binary; the other test does neither.

use locus_client::RobotSpec;
use locus_client::proto;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::http::get;
use locus_tests::prometheus::{Sample, scrape, total, value};
use locus_tests::step_frame as frame;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Scrapes until `ok` holds for the samples (gauges drop when a stream's task ends,
/// just after the client let go); at most 5 s.
async fn scrape_until(addr: SocketAddr, what: &str, ok: impl Fn(&[Sample]) -> bool) -> Vec<Sample> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let samples = scrape(addr).await;
        if ok(&samples) {
            return samples;
        }
        assert!(
            Instant::now() < deadline,
            "{what}: not reached: {samples:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn robot(field: &str, id: &str) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: Some(proto::PoseWithSigma {
            pose: Some(proto::Pose2 {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
            }),
            sigma_xy: 0.05,
            sigma_theta: 0.05,
        }),
        ignore_modeled_ball: false,
    }
}

/// Opens `GET path` and reads the answer until `needle` appears (or 5 s pass);
/// returns the open connection and what was read.
async fn read_until(addr: SocketAddr, path: &str, needle: &str) -> (tokio::net::TcpStream, String) {
    let mut stream = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n");
    stream.write_all(request.as_bytes()).await.expect("write");
    let text = read_more(&mut stream, String::new(), needle).await;
    (stream, text)
}

async fn read_more(stream: &mut tokio::net::TcpStream, mut text: String, needle: &str) -> String {
    let mut buf = [0u8; 8192];
    let deadline = Instant::now() + Duration::from_secs(5);
    while !text.contains(needle) {
        let left = deadline.saturating_duration_since(Instant::now());
        let n = tokio::time::timeout(left, stream.read(&mut buf))
            .await
            .unwrap_or_else(|_| panic!("no {needle:?} within 5 s in {text:?}"))
            .expect("read");
        assert!(n > 0, "connection closed before {needle:?}: {text:?}");
        text.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    text
}

#[tokio::test]
async fn metrics_count_what_was_sent() {
    let server = TestServer::start_with_http(ServerConfig::default()).await;
    let http = server.http_addr.expect("http side");
    let mut c = server.client().await;
    let field = "metrics-lab";
    c.create_field(
        field,
        "four-legged-2005",
        proto::BallFusionMode::PerceptRelations,
    )
    .await
    .unwrap();
    c.register_robot(&robot(field, "a")).await.unwrap();
    c.register_robot(&robot(field, "b")).await.unwrap();

    // PushFrame: 5 applied, 2 invalid (a stale sequence, a NaN odometry), 1 for a robot
    // that is not registered, 1 naming no field.
    for seq in 1..=5 {
        c.push_frame(frame(field, "a", seq)).await.unwrap();
    }
    assert!(c.push_frame(frame(field, "a", 3)).await.is_err());
    let mut nan = frame(field, "a", 6);
    nan.odometry.as_mut().unwrap().dx = f64::NAN;
    assert!(c.push_frame(nan).await.is_err());
    assert!(c.push_frame(frame(field, "zz", 1)).await.is_err());
    assert!(c.push_frame(frame("no-such-field", "a", 1)).await.is_err());
    // StreamFrames: 3 applied, the stream kept open.
    let mut stream = c.open_frame_stream().await.unwrap();
    for seq in 1..=3 {
        stream.exchange(frame(field, "b", seq)).await.unwrap();
    }
    // A WatchWorld and a monitor feed, open while scraping.
    let mut watch = c.watch_world(field, 10.0, 0).await.unwrap();
    watch.message().await.unwrap().expect("a first world");
    let (feed, first) =
        read_until(http, &format!("/api/fields/{field}/feed"), "event: world").await;
    assert!(first.starts_with("HTTP/1.1 200"), "{first}");
    assert!(first.contains("text/event-stream"), "{first}");
    // An HTTP request for a field that does not exist: 404, counted as a rejection.
    let (code, body) = get(http, "/api/fields/nope/world").await.unwrap();
    assert_eq!(code, 404, "{body}");
    assert!(body.contains("nope"), "{body}");

    let m = scrape(http).await;
    let frames =
        |f: &str, code: &str| value(&m, "locus_frames_total", &[("code", code), ("field", f)]);
    assert_eq!(frames(field, "ok"), Some(8.0));
    assert_eq!(frames(field, "invalid_argument"), Some(2.0));
    assert_eq!(frames(field, "not_found"), Some(1.0));
    assert_eq!(frames("", "not_found"), Some(1.0));
    assert_eq!(total(&m, "locus_frames_total"), 12.0);
    // Every frame that reached the field is in its latency histogram.
    let latency = |s: &str, extra: &[(&str, &str)]| {
        let mut labels = vec![("field", field)];
        labels.extend_from_slice(extra);
        value(&m, &format!("locus_frame_latency_seconds{s}"), &labels)
    };
    assert_eq!(latency("_count", &[]), Some(11.0));
    assert_eq!(latency("_bucket", &[("le", "+Inf")]), Some(11.0));
    assert!(latency("_sum", &[]).unwrap() > 0.0);
    // Filters ran for the 8 applied frames.
    let filter = |name: &str| value(&m, "locus_filter_update_seconds_count", &[("filter", name)]);
    assert_eq!(filter("mcl"), Some(8.0));
    assert_eq!(filter("ball"), Some(8.0));
    assert_eq!(filter("border"), None);
    // Rejected: 2 invalid frames, the unknown robot, the unknown field (gRPC), the
    // unknown field (HTTP).
    let rejected = |r: &str| value(&m, "locus_rejected_requests_total", &[("reason", r)]);
    assert_eq!(
        rejected("invalid_frame").unwrap_or(0.0) + rejected("invalid_argument").unwrap_or(0.0),
        2.0
    );
    assert_eq!(rejected("not_found"), Some(3.0));
    assert_eq!(total(&m, "locus_rejected_requests_total"), 5.0);
    // Current state: fields and robots of this server, the open streams and watchers.
    assert_eq!(value(&m, "locus_fields", &[]), Some(2.0));
    assert_eq!(value(&m, "locus_robots", &[("field", field)]), Some(2.0));
    assert_eq!(
        value(&m, "locus_robots", &[("field", "default")]),
        Some(0.0)
    );
    assert_eq!(value(&m, "locus_open_streams", &[]), Some(1.0));
    assert_eq!(value(&m, "locus_watchers", &[("kind", "grpc")]), Some(1.0));
    assert_eq!(value(&m, "locus_watchers", &[("kind", "http")]), Some(1.0));

    // Deleting the field ends its monitor feed with a `gone` event.
    let mut feed = feed;
    c.delete_field(field).await.unwrap();
    let rest = read_more(&mut feed, String::new(), "event: gone").await;
    assert!(rest.contains("was deleted"), "{rest}");
    drop((feed, watch));
    // Deleting the field ended its frame stream too, with NOT_FOUND.
    match stream.next_estimate().await {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), tonic::Code::NotFound, "{s:?}")
        }
        other => panic!("the stream should end with NOT_FOUND, got {other:?}"),
    }
    let m = scrape_until(http, "streams and watchers closed", |m| {
        value(m, "locus_open_streams", &[]) == Some(0.0)
            && value(m, "locus_watchers", &[("kind", "grpc")]) == Some(0.0)
            && value(m, "locus_watchers", &[("kind", "http")]) == Some(0.0)
    })
    .await;
    assert_eq!(value(&m, "locus_fields", &[]), Some(1.0));
    assert_eq!(value(&m, "locus_robots", &[("field", field)]), None);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn probes_say_alive_and_ready_and_not_ready_while_draining() {
    let mut config = ServerConfig::default();
    config.http.shutdown_drain_s = 1.5;
    let mut server = TestServer::start_with_http(config).await;
    let http = server.http_addr.expect("http side");
    assert_eq!(get(http, "/healthz").await.unwrap(), (200, "ok\n".into()));
    assert_eq!(get(http, "/readyz").await.unwrap(), (200, "ready\n".into()));
    let mut c = server.client().await;

    server.signal_shutdown();
    // Not ready as soon as shutdown begins, alive and serving gRPC while it drains.
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        let (code, body) = get(http, "/readyz")
            .await
            .expect("HTTP serves while draining");
        if code == 503 {
            assert_eq!(body, "not ready\n");
            break;
        }
        assert_eq!(code, 200, "{body}");
        assert!(
            Instant::now() < deadline,
            "/readyz still 200 after 1 s of shutdown"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(get(http, "/healthz").await.unwrap(), (200, "ok\n".into()));
    let world = c
        .get_world("default", 0)
        .await
        .expect("gRPC serves while draining");
    assert_eq!(world.field_id, "default");
    // A new connection is still accepted while draining.
    let mut fresh = server.client().await;
    assert_eq!(
        fresh
            .list_fields()
            .await
            .expect("a new gRPC connection while draining")
            .len(),
        1
    );

    server.stop().await.unwrap();
    assert!(
        get(http, "/healthz").await.is_err(),
        "HTTP side still answers after stop"
    );
}
