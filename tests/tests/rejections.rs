//! `locus_rejected_requests_total` counts every refusal that never reaches a handler's
//! `to_status`, once each: UNAUTHENTICATED (no or unknown token), PERMISSION_DENIED
//! (outside the token's scope, also a frame on a stream), the rate limit and the
//! connection cap — against real servers on 127.0.0.1:0, with `/metrics` scraped
//! before and after and the counter's rise per reason compared with the refusals the
//! clients saw.
//!
//! The metrics recorder is process-wide and every refusal in this binary moves it, so
//! this binary has one test, which provokes the refusals one server at a time and
//! checks that no other reason moved.

use locus_client::proto;
use locus_client::{BearerToken, ClientError, LocusClient, RobotSpec};
use locus_server::auth::{AuthConfig, Role, TokenEntry, hash_token};
use locus_server::config::ServerConfig;
use locus_tests::prometheus::{Sample, scrape};
use locus_tests::{TestServer, step_frame};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::AsyncReadExt;
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

const REJECTED: &str = "locus_rejected_requests_total";

/// Every `reason` of the rejected counter and its value.
fn rejected(samples: &[Sample]) -> BTreeMap<String, f64> {
    samples
        .iter()
        .filter(|s| s.name == REJECTED)
        .map(|s| (s.labels.get("reason").cloned().unwrap_or_default(), s.value))
        .collect()
}

/// How much each reason rose from `before` to now (reasons that did not move left out).
async fn rise(metrics: SocketAddr, before: &BTreeMap<String, f64>) -> BTreeMap<String, f64> {
    rejected(&scrape(metrics).await)
        .into_iter()
        .map(|(reason, v)| {
            let d = v - before.get(&reason).copied().unwrap_or(0.0);
            (reason, d)
        })
        .filter(|(_, d)| *d != 0.0)
        .collect()
}

fn expect(pairs: &[(&str, usize)]) -> BTreeMap<String, f64> {
    pairs
        .iter()
        .map(|(r, n)| (r.to_string(), *n as f64))
        .collect()
}

/// The status code of a failed call (panics on success or a transport error).
fn code<T: std::fmt::Debug>(r: Result<T, ClientError>) -> Code {
    match r {
        Err(ClientError::Status(s)) => s.code(),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

async fn client(server: &TestServer, token: Option<&str>) -> LocusClient {
    let channel = Channel::from_shared(server.url())
        .unwrap()
        .connect()
        .await
        .expect("connect");
    LocusClient::with_token(channel, BearerToken::new(token).expect("token"))
}

fn token(name: &str, secret: &str, role: Role, field: Option<&str>, robots: &[&str]) -> TokenEntry {
    TokenEntry {
        name: name.into(),
        role,
        sha256: hash_token(secret),
        field: field.map(str::to_string),
        robots: robots.iter().map(|r| r.to_string()).collect(),
    }
}

/// A server with an observer token and a robot token for `r1` on `default`.
fn auth_config() -> ServerConfig {
    let c = ServerConfig {
        auth: AuthConfig {
            allow_unauthenticated: false,
            tokens: vec![
                token("screen", "observer-secret", Role::Observer, None, &[]),
                token(
                    "robot-1",
                    "robot-secret",
                    Role::Robot,
                    Some("default"),
                    &["r1"],
                ),
            ],
        },
        ..ServerConfig::default()
    };
    c.validate().expect("valid config");
    c
}

fn robot(id: &str) -> RobotSpec {
    RobotSpec {
        field_id: "default".into(),
        robot_id: id.into(),
        team: String::new(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    }
}

/// Authentication and scope refusals; returns (unauthenticated, permission_denied) seen.
async fn auth_refusals() -> (usize, usize) {
    let server = TestServer::start(auth_config()).await;
    let mut unauthenticated = 0;
    for token in [None, Some("guessed"), Some("robot-secret-not")] {
        let mut c = client(&server, token).await;
        assert_eq!(code(c.list_fields().await), Code::Unauthenticated);
        assert_eq!(
            code(c.push_frame(step_frame("default", "r1", 1)).await),
            Code::Unauthenticated
        );
        unauthenticated += 2;
    }
    let mut denied = 0;
    let mut screen = client(&server, Some("observer-secret")).await;
    screen.list_fields().await.expect("an observer may list");
    assert_eq!(
        code(screen.register_robot(&robot("r1")).await),
        Code::PermissionDenied
    );
    denied += 1;
    let mut r1 = client(&server, Some("robot-secret")).await;
    r1.register_robot(&robot("r1"))
        .await
        .expect("its own robot");
    assert_eq!(
        code(r1.register_robot(&robot("r2")).await),
        Code::PermissionDenied
    );
    denied += 1;

    // A lenient stream: a frame of another robot is answered with a rejection, the
    // stream goes on and the next (own) frame is applied.
    let (tx, rx) = mpsc::channel(4);
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    request
        .metadata_mut()
        .insert("locus-invalid-frames", "answer".parse().unwrap());
    let mut estimates = r1
        .raw()
        .stream_frames(request)
        .await
        .expect("open the stream")
        .into_inner();
    tx.send(step_frame("default", "r2", 1)).await.unwrap();
    let e = estimates.next().await.expect("an answer").expect("goes on");
    let why = e.rejected.expect("the other robot's frame is refused");
    assert_eq!(why.code, Code::PermissionDenied as i32, "{}", why.message);
    denied += 1;
    tx.send(step_frame("default", "r1", 1)).await.unwrap();
    let e = estimates.next().await.expect("an answer").expect("goes on");
    assert!(e.rejected.is_none(), "{:?}", e.rejected);
    drop(tx);
    assert!(estimates.next().await.is_none());
    server.stop().await.unwrap();
    (unauthenticated, denied)
}

/// Rate-limit refusals: a burst of 5 and a refill of one call per 100 s, so the
/// count is exact; returns how many calls were refused.
async fn rate_refusals() -> usize {
    let mut config = ServerConfig::default();
    config.limits.requests_per_s_per_peer = 0.01;
    config.limits.request_burst_per_peer = 5;
    let server = TestServer::start(config).await;
    let mut c = client(&server, None).await;
    let mut limited = 0;
    for _ in 0..12 {
        match c.list_fields().await {
            Ok(_) => {}
            Err(ClientError::Status(s)) if s.code() == Code::ResourceExhausted => {
                assert!(s.message().starts_with("rate limit"), "{s:?}");
                limited += 1;
            }
            Err(e) => panic!("{e:?}"),
        }
    }
    assert_eq!(limited, 12 - 5, "a burst of 5, then refusals");
    server.stop().await.unwrap();
    limited
}

/// Connections over the cap; returns how many the server closed at once.
async fn connection_refusals() -> usize {
    let cap = 2;
    let mut config = ServerConfig::default();
    config.limits.max_connections = cap;
    let server = TestServer::start(config).await;
    let mut held = Vec::new();
    for _ in 0..cap {
        held.push(TcpStream::connect(server.addr).await.unwrap());
    }
    let mut refused = 0;
    for _ in 0..3 {
        let mut extra = TcpStream::connect(server.addr).await.unwrap();
        let mut buf = [0u8; 64];
        // The server closes it after counting: end-of-file (or a reset).
        match tokio::time::timeout(Duration::from_secs(5), extra.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => refused += 1,
            Ok(Ok(n)) => panic!("a connection over the cap got {n} bytes"),
            Err(_) => panic!("a connection over the cap stayed open"),
        }
    }
    drop(held);
    server.stop().await.unwrap();
    refused
}

#[tokio::test]
async fn refusals_before_the_handlers_count_once_by_reason() {
    // Scraped only: this server refuses nothing.
    let metrics = TestServer::start_with_http(ServerConfig::default()).await;
    let http = metrics.http_addr.expect("http side");

    let before = rejected(&scrape(http).await);
    let (unauthenticated, denied) = auth_refusals().await;
    assert_eq!(
        rise(http, &before).await,
        expect(&[
            ("unauthenticated", unauthenticated),
            ("permission_denied", denied)
        ]),
        "after {unauthenticated} UNAUTHENTICATED and {denied} PERMISSION_DENIED answers"
    );

    let before = rejected(&scrape(http).await);
    let limited = rate_refusals().await;
    assert_eq!(
        rise(http, &before).await,
        expect(&[("rate_limited", limited)]),
        "after {limited} rate-limit refusals"
    );

    let before = rejected(&scrape(http).await);
    let refused = connection_refusals().await;
    assert_eq!(
        rise(http, &before).await,
        expect(&[("connection_limit", refused)]),
        "after {refused} connections over the cap"
    );
    metrics.stop().await.unwrap();
}
