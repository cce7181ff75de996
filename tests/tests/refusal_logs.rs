//! What an operator sees of refusals (issue 13, item 5), from the real server's logs
//! captured in this process: every refused request once at `debug` with its code, RPC,
//! field, robot and peer; per cause a count at `info` at most once per second;
//! registrations at `debug`, never `info`.
//!
//! One test in this file: it installs the process-wide log subscriber.

use locus_client::{ClientError, ConnectOptions, RobotSpec, proto};
use locus_server::auth::{Role, TokenEntry, hash_token};
use locus_server::config::ServerConfig;
use locus_tests::{TestServer, step_frame};
use serde_json::Value;
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::Code;

/// Every log line of the process, as written.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Captured {
    fn lines(&self) -> Vec<Value> {
        String::from_utf8(self.0.lock().unwrap().clone())
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
            .collect()
    }
}

const SUMMARY: &str =
    "refused (count since the last summary of this cause, at most one per second)";

fn with<'a>(lines: &'a [Value], level: &str, message: &str) -> Vec<&'a Value> {
    lines
        .iter()
        .filter(|l| l["level"] == level && l["fields"]["message"] == message)
        .collect()
}

fn code(r: Result<impl std::fmt::Debug, ClientError>) -> Code {
    match r {
        Err(ClientError::Status(s)) => s.code(),
        other => panic!("expected a refusal: {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_are_logged_once_each_at_debug_and_summarized_at_info_at_most_once_a_second() {
    let logs = Captured::default();
    let writer = logs.clone();
    tracing::subscriber::set_global_default(
        tracing_subscriber::fmt()
            .json()
            .with_env_filter(tracing_subscriber::EnvFilter::new("locus_server=debug"))
            .with_writer(move || writer.clone())
            .finish(),
    )
    .expect("the only subscriber of this test binary");

    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let spec = RobotSpec {
        field_id: "default".into(),
        robot_id: "r1".into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    };
    c.register_robot(&spec).await.unwrap();

    // N refusals of one cause, as fast as they come back, and one of another.
    const N: usize = 200;
    let start = Instant::now();
    for _ in 0..N {
        assert_eq!(code(c.get_world("nowhere", 0).await), Code::NotFound);
    }
    let elapsed = start.elapsed();
    let mut bad = step_frame("default", "r1", 1);
    bad.ball = Some(proto::BallPercept {
        bearing: 0.1,
        distance: f64::NAN,
        distance_from_width: false,
    });
    assert_eq!(code(c.push_frame(bad).await), Code::InvalidArgument);
    server.stop().await.unwrap();

    // With tokens: a call without one and a call outside the token's role are logged
    // once each too (the interceptor sees no method: its RPC is the service).
    let mut config = ServerConfig::default();
    config.auth.tokens = vec![TokenEntry {
        name: "screen".into(),
        role: Role::Observer,
        sha256: hash_token("observer-secret"),
        field: None,
        robots: Vec::new(),
    }];
    let server = TestServer::start(config).await;
    let mut anonymous = server.client().await;
    assert_eq!(code(anonymous.list_fields().await), Code::Unauthenticated);
    let mut observer = ConnectOptions {
        token: Some("observer-secret".into()),
        ..ConnectOptions::new(&server.url(), Duration::from_secs(5))
    }
    .connect()
    .await
    .unwrap();
    assert_eq!(
        code(observer.delete_field("default").await),
        Code::PermissionDenied
    );
    server.stop().await.unwrap();

    let lines = logs.lines();
    let refused = with(&lines, "DEBUG", "request refused");
    let not_found: Vec<_> = refused
        .iter()
        .filter(|l| l["fields"]["rpc"] == "GetWorld")
        .collect();
    assert_eq!(not_found.len(), N, "each refusal logged exactly once");
    for l in &not_found {
        let f = &l["fields"];
        assert_eq!(f["code"], "NOT_FOUND", "{l}");
        assert_eq!(f["field_id"], "nowhere", "{l}");
        let peer = f["peer"].as_str().unwrap_or_default();
        assert!(peer.starts_with("Some(127.0.0.1:"), "{l}");
    }
    let push: Vec<_> = refused
        .iter()
        .filter(|l| l["fields"]["rpc"] == "PushFrame")
        .collect();
    assert_eq!(push.len(), 1, "{refused:?}");
    let f = &push[0]["fields"];
    assert_eq!(
        (&f["code"], &f["field_id"], &f["robot_id"]),
        (&"INVALID_ARGUMENT".into(), &"default".into(), &"r1".into()),
        "{f}"
    );
    assert!(
        f["detail"].as_str().unwrap().contains("ball.distance"),
        "{f}"
    );

    // Summaries of the NOT_FOUND cause: the first at once, with a count of 1; then at
    // most one per started second; together they never count more than N.
    let summaries: Vec<_> = with(&lines, "INFO", SUMMARY)
        .into_iter()
        .filter(|l| l["fields"]["cause"] == "GetWorld NOT_FOUND")
        .collect();
    assert!(!summaries.is_empty());
    assert_eq!(summaries[0]["fields"]["count"], 1);
    let most = 1 + elapsed.as_secs() as usize;
    assert!(
        summaries.len() <= most,
        "{} summaries in {elapsed:?}",
        summaries.len()
    );
    let counted: u64 = summaries
        .iter()
        .map(|l| l["fields"]["count"].as_u64().unwrap())
        .sum();
    assert!(counted as usize <= N);
    assert_eq!(
        with(&lines, "INFO", SUMMARY)
            .iter()
            .filter(|l| l["fields"]["cause"] == "PushFrame INVALID_ARGUMENT")
            .count(),
        1
    );
    let by_code = |code: &str| {
        refused
            .iter()
            .filter(|l| l["fields"]["code"] == code)
            .copied()
            .collect::<Vec<_>>()
    };
    let unauthenticated = by_code("UNAUTHENTICATED");
    assert_eq!(unauthenticated.len(), 1, "{unauthenticated:?}");
    assert_eq!(unauthenticated[0]["fields"]["rpc"], "Localization");
    assert!(
        unauthenticated[0]["fields"]["peer"]
            .as_str()
            .unwrap()
            .starts_with("Some(127.0.0.1:")
    );
    let denied = by_code("PERMISSION_DENIED");
    assert_eq!(denied.len(), 1, "{denied:?}");
    let f = &denied[0]["fields"];
    assert_eq!(
        (&f["rpc"], &f["field_id"]),
        (&"DeleteField".into(), &"default".into())
    );
    assert!(f["detail"].as_str().unwrap().contains("'screen'"), "{f}");
    assert!(!f.to_string().contains("observer-secret"), "{f}");
    println!(
        "{N} refusals in {elapsed:?}: {} debug lines, {} info summaries",
        not_found.len(),
        summaries.len()
    );

    // The registration is at debug; nothing about registering reaches info.
    let registered = with(&lines, "DEBUG", "robot registered");
    assert_eq!(registered.len(), 1, "{lines:?}");
    assert_eq!(registered[0]["fields"]["robot_id"], "r1");
    let info_about_robots: Vec<_> = lines
        .iter()
        .filter(|l| l["level"] == "INFO" && l.to_string().contains("regist"))
        .collect();
    assert!(info_about_robots.is_empty(), "{info_about_robots:?}");
}
