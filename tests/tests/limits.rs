//! Connection hygiene and resource caps (issue 13, item 3), against the real server on
//! 127.0.0.1:0: the connection cap, the idle timeout, the per-peer rate limit and the
//! caps on watchers and robots.

use locus_client::RobotSpec;
use locus_client::proto;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

fn robot(field: &str, id: &str) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: String::new(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    }
}

/// How long until the server closes `socket` (it reads end-of-file or an error);
/// `None` if it is still open after `wait`.
async fn closed_within(socket: &mut TcpStream, wait: Duration) -> Option<Duration> {
    let start = Instant::now();
    let mut buf = [0u8; 1024];
    loop {
        match tokio::time::timeout(wait.saturating_sub(start.elapsed()), socket.read(&mut buf))
            .await
        {
            Err(_) => return None,
            Ok(Ok(0)) | Ok(Err(_)) => return Some(start.elapsed()),
            // The server's HTTP/2 preface: keep reading.
            Ok(Ok(_)) => continue,
        }
    }
}

#[tokio::test]
async fn with_the_connection_cap_full_health_answers_and_the_next_connection_is_refused() {
    let cap = 64;
    let mut config = ServerConfig::default();
    config.limits.max_connections = cap;
    let server = TestServer::start(config).await;
    let channel = tonic::transport::Endpoint::from_shared(server.url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = HealthClient::new(channel);
    health
        .check(HealthCheckRequest::default())
        .await
        .expect("health before");
    // Fill the rest of the cap with idle sockets that never speak.
    let mut idle = Vec::new();
    for _ in 1..cap {
        idle.push(TcpStream::connect(server.addr).await.unwrap());
    }
    // One more: accepted and closed at once.
    let mut extra = TcpStream::connect(server.addr).await.unwrap();
    let refused = closed_within(&mut extra, Duration::from_secs(5)).await;
    let refused = refused.expect("the connection over the cap is closed at once");
    println!("connection over the cap closed after {refused:?}");
    assert!(refused < Duration::from_secs(2), "{refused:?}");

    let mut latencies = Vec::new();
    for _ in 0..500 {
        let t = Instant::now();
        health
            .check(HealthCheckRequest::default())
            .await
            .expect("health answers with the cap full");
        latencies.push(t.elapsed());
    }
    latencies.sort();
    let p99 = latencies[latencies.len() * 99 / 100];
    println!(
        "Health/Check with {cap} connections held: p50 {:?}, p99 {p99:?} (target ≤ 10 ms)",
        latencies[latencies.len() / 2]
    );
    assert!(p99 < Duration::from_millis(500), "p99 {p99:?}");

    // Freeing one slot lets a new client in.
    drop(idle.pop());
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut c = locus_client::LocusClient::connect(&server.url(), Duration::from_secs(5))
        .await
        .expect("a new client connects once a slot is free");
    c.list_fields().await.expect("and is served");
    drop(idle);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn silent_connections_are_closed_after_the_handshake_and_idle_timeouts() {
    let mut config = ServerConfig::default();
    config.limits.handshake_timeout_s = 0.5;
    config.limits.idle_timeout_s = 1.0;
    config.limits.http2_keepalive_interval_s = 0.3;
    let server = TestServer::start(config).await;
    let mut silent = TcpStream::connect(server.addr).await.unwrap();
    let closed = closed_within(&mut silent, Duration::from_secs(10))
        .await
        .expect("a socket that never speaks is closed");
    println!("silent socket closed after {closed:?}");
    assert!(closed >= Duration::from_millis(400), "{closed:?}");
    // A peer that completes the HTTP/2 preface and then goes silent (it ignores the
    // server's pings): closed after the idle timeout.
    let mut quiet = TcpStream::connect(server.addr).await.unwrap();
    quiet
        .write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0")
        .await
        .unwrap();
    let closed = closed_within(&mut quiet, Duration::from_secs(10))
        .await
        .expect("an idle connection is closed");
    println!("idle HTTP/2 connection closed after {closed:?}");
    assert!(closed >= Duration::from_millis(900), "{closed:?}");
    // A live client answers keepalive pings, so it outlives the idle timeout.
    let mut c = server.client().await;
    c.list_fields().await.unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    c.list_fields().await.expect("a live client is never idle");
    server.stop().await.unwrap();
}

#[tokio::test]
async fn the_per_peer_rate_limit_answers_resource_exhausted() {
    let mut config = ServerConfig::default();
    config.limits.requests_per_s_per_peer = 5.0;
    config.limits.request_burst_per_peer = 10;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    let mut codes = Vec::new();
    for _ in 0..30 {
        codes.push(match c.list_fields().await {
            Ok(_) => Code::Ok,
            Err(locus_client::ClientError::Status(s)) => {
                if s.code() == Code::ResourceExhausted {
                    assert!(s.message().starts_with("rate limit"), "{s:?}");
                    // The next token comes 1/5 s later: retry after that.
                    let pushback = s.metadata().get("grpc-retry-pushback-ms");
                    assert_eq!(pushback.and_then(|v| v.to_str().ok()), Some("200"), "{s:?}");
                }
                s.code()
            }
            Err(e) => panic!("{e:?}"),
        });
    }
    let ok = codes.iter().filter(|c| **c == Code::Ok).count();
    let limited = codes
        .iter()
        .filter(|c| **c == Code::ResourceExhausted)
        .count();
    assert_eq!(ok + limited, 30, "{codes:?}");
    assert!(
        (10..=13).contains(&ok),
        "burst of 10 and a little refill: {ok}"
    );
    // Health checks are not counted: with the bucket empty (the last calls were
    // refused) every one of them answers; counted, all but a refill's worth would not.
    let mut health = HealthClient::new(c.channel());
    for _ in 0..50 {
        let r = health
            .check(HealthCheckRequest::default())
            .await
            .expect("health is not rate limited");
        assert_eq!(r.into_inner().status, ServingStatus::Serving as i32);
    }
    // After a pause the bucket has refilled.
    tokio::time::sleep(Duration::from_millis(600)).await;
    c.list_fields().await.expect("refilled after a pause");
    server.stop().await.unwrap();
}

#[tokio::test]
async fn watcher_and_robot_caps_answer_resource_exhausted() {
    let mut config = ServerConfig::default();
    config.limits.max_watchers = 2;
    config.limits.max_frame_streams = 1;
    config.limits.max_robots = 3;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    let w1 = c.watch_world("default", 1.0, 0).await.unwrap();
    let _w2 = c.watch_world("default", 1.0, 0).await.unwrap();
    match c.watch_world("default", 1.0, 0).await {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}")
        }
        other => panic!("third watcher: {other:?}"),
    }
    drop(w1);
    // The closed watcher's slot comes back once the server notices.
    let mut reopened = false;
    for _ in 0..50 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        if c.watch_world("default", 1.0, 0).await.is_ok() {
            reopened = true;
            break;
        }
    }
    assert!(reopened, "a closed watcher frees its slot");

    // One frame stream, then the cap.
    let first = c.open_frame_stream().await.unwrap();
    match c.open_frame_stream().await {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}")
        }
        Err(e) => panic!("second frame stream: {e:?}"),
        Ok(_) => panic!("second frame stream accepted"),
    }
    drop(first);

    // Three robots on two fields, then the cap.
    c.create_field("b", "middle-size-2001", proto::BallFusionMode::Unspecified)
        .await
        .unwrap();
    c.register_robot(&robot("default", "r1")).await.unwrap();
    c.register_robot(&robot("b", "r2")).await.unwrap();
    c.register_robot(&robot("b", "r3")).await.unwrap();
    let refused = c.register_robot(&robot("default", "r4")).await;
    match refused {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}")
        }
        other => panic!("fourth robot: {other:?}"),
    }
    // Unregistering and deleting a field give slots back.
    c.unregister_robot("default", "r1").await.unwrap();
    c.register_robot(&robot("default", "r4")).await.unwrap();
    c.delete_field("b").await.unwrap();
    c.register_robot(&robot("default", "r5")).await.unwrap();
    c.register_robot(&robot("default", "r6")).await.unwrap();
    assert!(c.register_robot(&robot("default", "r7")).await.is_err());
    assert_eq!(c.get_world("default", 0).await.unwrap().robots.len(), 3);
    server.stop().await.unwrap();
}

/// Resident memory of this process (server and client sides together), KiB.
fn rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// Memory per idle connection, open frame stream, robot and field: the costs that,
/// times the `[limits]`, bound what abuse can take. Prints; run it by itself (RSS is
/// per process):
/// `cargo test -p locus-tests --test limits memory_per_item -- --ignored --nocapture`
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "measurement; prints numbers"]
async fn memory_per_item() {
    let mut config = ServerConfig::default();
    config.limits.max_fields = 2000;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    let settle = || tokio::time::sleep(Duration::from_millis(300));
    settle().await;

    let fields = 300;
    let before = rss_kib();
    for f in 0..fields {
        c.create_field(
            &format!("m{f}"),
            "four-legged-2005",
            proto::BallFusionMode::Unspecified,
        )
        .await
        .unwrap();
    }
    settle().await;
    let per_field = (rss_kib() - before) as f64 / fields as f64;

    let robots = 1000;
    let before = rss_kib();
    for r in 0..robots {
        c.register_robot(&robot(&format!("m{}", r % fields), &format!("r{r}")))
            .await
            .unwrap();
    }
    settle().await;
    let per_robot = (rss_kib() - before) as f64 / robots as f64;

    // Streams of robots registered above, each bound by one frame.
    let n = 200;
    let before = rss_kib();
    let mut streams = Vec::new();
    for r in 0..n {
        let mut s = c.open_frame_stream().await.unwrap();
        let frame = proto::Frame {
            field_id: format!("m{}", r % fields),
            robot_id: format!("r{r}"),
            sequence: 1,
            ..Default::default()
        };
        s.exchange(frame).await.unwrap();
        streams.push(s);
    }
    settle().await;
    let per_stream = (rss_kib() - before) as f64 / n as f64;

    let n = 300;
    let before = rss_kib();
    let mut sockets = Vec::new();
    for _ in 0..n {
        let mut s = TcpStream::connect(server.addr).await.unwrap();
        s.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0")
            .await
            .unwrap();
        sockets.push(s);
    }
    settle().await;
    let per_connection = (rss_kib() - before) as f64 / n as f64;
    println!("RSS per idle HTTP/2 connection: {per_connection:.1} KiB");
    println!("RSS per open frame stream (client and server side): {per_stream:.1} KiB");
    println!("RSS per field (four-legged-2005, no robots): {per_field:.1} KiB");
    println!("RSS per MCL robot: {per_robot:.1} KiB");
    drop((sockets, streams));
    server.stop().await.unwrap();
}

/// The outcome of one ListFields: OK, or the refusal's code and message.
async fn list_outcome(c: &mut locus_client::LocusClient) -> (Code, String) {
    match c.list_fields().await {
        Ok(_) => (Code::Ok, String::new()),
        Err(locus_client::ClientError::Status(s)) => (s.code(), s.message().to_string()),
        Err(e) => panic!("{e:?}"),
    }
}

/// `n` ListFields; their codes in order.
async fn codes(c: &mut locus_client::LocusClient, n: usize) -> Vec<(Code, String)> {
    let mut out = Vec::new();
    for _ in 0..n {
        out.push(list_outcome(c).await);
    }
    out
}

#[tokio::test]
async fn the_rate_limit_is_per_token_and_per_peer_for_requests_without_a_known_token() {
    use locus_server::auth::{AuthConfig, Role, TokenEntry, hash_token};
    let mut config = ServerConfig::default();
    // A burst of 5 and a refill so slow (one call per 100 s) that the test never sees
    // it: every count below is exact.
    config.limits.requests_per_s_per_peer = 0.01;
    config.limits.request_burst_per_peer = 5;
    let observer = |name: &str, token: &str| TokenEntry {
        name: name.into(),
        role: Role::Observer,
        sha256: hash_token(token),
        field: None,
        robots: Vec::new(),
    };
    config.auth = AuthConfig {
        allow_unauthenticated: false,
        tokens: vec![
            observer("screen-a", "token-a"),
            observer("screen-b", "token-b"),
        ],
    };
    let server = TestServer::start(config).await;
    let url = server.url();
    let connect = |token: Option<&str>| {
        let options = locus_client::ConnectOptions {
            token: token.map(str::to_string),
            ..locus_client::ConnectOptions::new(&url, Duration::from_secs(5))
        };
        async move { options.connect().await }
    };
    let exhausted_for = |outcome: &(Code, String), whose: &str| {
        outcome.0 == Code::ResourceExhausted
            && outcome.1.starts_with("rate limit")
            && outcome.1.contains(whose)
    };

    // Token a, first connection: its burst, then RESOURCE_EXHAUSTED naming the token
    // (its name, never the secret).
    let mut a1 = connect(Some("token-a")).await.unwrap();
    let got = codes(&mut a1, 8).await;
    assert!(got[..5].iter().all(|(c, _)| *c == Code::Ok), "{got:?}");
    assert!(
        got[5..]
            .iter()
            .all(|o| exhausted_for(o, "token 'screen-a'")),
        "{got:?}"
    );
    assert!(got.iter().all(|(_, m)| !m.contains("token-a")), "{got:?}");

    // Token b from the same address has a budget of its own.
    let mut b = connect(Some("token-b")).await.unwrap();
    let got = codes(&mut b, 6).await;
    assert!(got[..5].iter().all(|(c, _)| *c == Code::Ok), "{got:?}");
    assert!(exhausted_for(&got[5], "token 'screen-b'"), "{got:?}");

    // Token a on a second connection shares the first one's (spent) budget.
    let mut a2 = connect(Some("token-a")).await.unwrap();
    let got = codes(&mut a2, 3).await;
    assert!(
        got.iter().all(|o| exhausted_for(o, "token 'screen-a'")),
        "{got:?}"
    );

    // Requests without a known token count against the peer address, whose budget the
    // token requests above did not touch: a made-up token opens no fresh bucket.
    let mut guesser = connect(Some("guessed")).await.unwrap();
    let got = codes(&mut guesser, 3).await;
    assert!(
        got.iter().all(|(c, _)| *c == Code::Unauthenticated),
        "{got:?}"
    );
    let mut anonymous = connect(None).await.unwrap();
    let got = codes(&mut anonymous, 4).await;
    assert!(
        got[..2].iter().all(|(c, _)| *c == Code::Unauthenticated),
        "{got:?}"
    );
    assert!(
        got[2..].iter().all(|o| exhausted_for(o, "from 127.0.0.1")),
        "{got:?}"
    );
    server.stop().await.unwrap();
}
