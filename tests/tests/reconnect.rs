//! Clients come back by themselves: `locus load` (its library function) keeps running
//! across a server restart on the same port and data directory, every robot streams
//! again within 2 s of the server answering health, and the run cleans up its fields;
//! a server that never comes back fails the robots for good; an overloaded one is
//! ridden out by its retry pushback.

use futures::future::join_all;
use locus_client::load::{LoadConfig, LoadReport, run_load};
use locus_client::reconnect::{Backoff, ReconnectingRobot};
use locus_client::{ConnectOptions, RobotSpec, proto};
use locus_server::config::ServerConfig;
use locus_tests::{TempDir, TestServer, step_frame};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn load_config(url: &str, duration_s: f64, give_up_s: f64) -> LoadConfig {
    LoadConfig {
        connection: ConnectOptions::new(url, Duration::from_secs(5)),
        fields: 4,
        robots_per_field: 5,
        rate_hz: 20.0,
        duration: Duration::from_secs_f64(duration_s),
        connections: 2,
        field_prefix: "restart-".into(),
        give_up_after: Duration::from_secs_f64(give_up_s),
        server_pid: None,
        // The restart timing of these tests starts with the load itself.
        ceiling_duration: Duration::ZERO,
        percepts_per_frame: locus_client::load::DEFAULT_PERCEPTS_PER_FRAME,
        clocks: locus_client::load::RobotClocks::Independent { seed: 1 },
        warmup: Duration::ZERO,
    }
}

/// Polls health until SERVING; returns when it first answered so, µs since the epoch.
async fn serving_since(url: &str) -> u64 {
    for _ in 0..500 {
        if let Ok(channel) = tonic::transport::Endpoint::from_shared(url.to_string())
            .expect("a URL")
            .connect()
            .await
            && let Ok(r) = HealthClient::new(channel)
                .check(HealthCheckRequest {
                    service: String::new(),
                })
                .await
            && r.into_inner().status == ServingStatus::Serving as i32
        {
            return unix_us();
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("server at {url} never answered health");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_robot_streams_again_within_2_s_of_a_server_restart() {
    let dir = TempDir::new("reconnect");
    let mut config = ServerConfig::default();
    config.store.data_dir = dir.path().display().to_string();
    let server = TestServer::start(config.clone()).await;
    let (addr, url) = (server.addr, server.url());
    let load = tokio::spawn({
        let cfg = load_config(&url, 6.0, 10.0);
        async move { run_load(&cfg).await }
    });
    tokio::time::sleep(Duration::from_secs(2)).await;
    server.stop().await.unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let server = TestServer::start_at(addr, config).await;
    let healthy_at = serving_since(&url).await;
    let r: LoadReport = load.await.unwrap().expect("the load run succeeds");
    let back_s = r.last_recovered_unix_us.expect("the robots recovered") as f64 * 1e-6
        - healthy_at as f64 * 1e-6;
    println!(
        "{} robots: {} reconnects, {} re-registrations, longest downtime {:.2} s, \
         last robot back {:.3} s after health answered SERVING",
        r.robots, r.reconnects, r.reregistrations, r.max_downtime_s, back_s
    );
    assert_eq!(r.robots_failed, 0, "{r:?}");
    assert!(
        r.reconnects >= r.robots as u64,
        "every robot reconnected: {r:?}"
    );
    assert_eq!(r.reregistrations, 0, "the store kept every robot");
    assert!(back_s <= 2.0, "last robot back {back_s:.3} s after health");
    // Frames flowed after the restart too: 6 s at 20 Hz, about 1 s down, 2 s before it.
    assert!(r.frames as f64 > r.robots as f64 * 20.0 * 3.0, "{r:?}");
    let mut c = server.client().await;
    let left: Vec<String> = c
        .list_fields()
        .await
        .unwrap()
        .into_iter()
        .map(|f| f.field_id)
        .filter(|id| id.starts_with(&r.field_prefix))
        .collect();
    assert!(left.is_empty(), "fields left behind: {left:?}");
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_in_memory_restart_registers_the_robots_and_fields_again() {
    let server = TestServer::start(ServerConfig::default()).await;
    let (addr, url) = (server.addr, server.url());
    let load = tokio::spawn({
        let cfg = load_config(&url, 4.0, 10.0);
        async move { run_load(&cfg).await }
    });
    tokio::time::sleep(Duration::from_millis(1500)).await;
    server.stop().await.unwrap();
    let server = TestServer::start_at(addr, ServerConfig::default()).await;
    let r = load.await.unwrap().expect("the load run succeeds");
    assert_eq!(r.robots_failed, 0, "{r:?}");
    assert_eq!(r.reregistrations, r.robots as u64, "{r:?}");
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_that_never_comes_back_fails_the_robots_for_good() {
    let server = TestServer::start(ServerConfig::default()).await;
    let url = server.url();
    let load = tokio::spawn({
        let cfg = load_config(&url, 6.0, 1.0);
        async move { run_load(&cfg).await }
    });
    tokio::time::sleep(Duration::from_secs(1)).await;
    server.stop().await.unwrap();
    let r = load.await.unwrap().expect("a report");
    assert_eq!(r.robots_failed, r.robots, "{r:?}");
}

/// A full frame queue is an overload, not a refusal: the server answers
/// RESOURCE_EXHAUSTED with gRPC's retry pushback, and reconnecting robots send the
/// frame again after it, so every frame is applied, in order, and no robot fails.
/// A limit that waiting does not lift (the field's robot count) carries no pushback.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_ride_out_a_full_frame_queue_by_its_retry_pushback() {
    const ROBOTS: usize = 24;
    const MAX_ROUNDS: u64 = 60;
    let mut config = ServerConfig::default();
    config.limits.frame_queue_per_field = 1;
    config.limits.compute_threads = 1;
    config.limits.requests_per_s_per_peer = 1e6;
    config.limits.request_burst_per_peer = 1_000_000;
    config.limits.max_robots_per_field = ROBOTS;
    let server = TestServer::start(config).await;
    let mut c = server.client().await;
    c.create_field(
        "busy",
        "four-legged-2005",
        proto::BallFusionMode::PerceptRelations,
    )
    .await
    .unwrap();
    let mut robots = Vec::new();
    for i in 0..ROBOTS {
        let spec = RobotSpec {
            field_id: "busy".into(),
            robot_id: format!("r{i}"),
            team: String::new(),
            localizer: proto::LocalizerKind::Mcl,
            initial_pose: None,
            ignore_modeled_ball: false,
        };
        c.register_robot(&spec).await.unwrap();
        let client = server.client().await;
        robots.push(ReconnectingRobot::new(
            client,
            spec,
            None,
            Backoff::default(),
        ));
    }
    let mut pushbacks = 0;
    let mut rounds = 0;
    for round in 1..=MAX_ROUNDS {
        rounds = round;
        let sends = robots.iter_mut().enumerate().map(|(i, robot)| async move {
            let r = robot
                .exchange(step_frame("busy", &format!("r{i}"), round))
                .await;
            (i, r)
        });
        for (i, result) in join_all(sends).await {
            let estimate = result
                .unwrap_or_else(|e| panic!("robot {i}, round {round}: {e}"))
                .expect("an estimate (nothing was applied before a lost connection)");
            assert_eq!(estimate.sequence, round, "robot {i}: its own frame");
        }
        pushbacks = robots.iter().map(|r| r.stats.pushbacks).sum::<u64>();
        if pushbacks > 0 {
            break;
        }
    }
    println!("{pushbacks} frames sent again after a pushback in {rounds} rounds");
    assert!(
        pushbacks > 0,
        "the queue never filled in {MAX_ROUNDS} rounds"
    );
    for (i, r) in robots.iter().enumerate() {
        assert_eq!(r.stats.reconnects, 0, "robot {i}: an overload is no outage");
    }
    let world = c.get_world("busy", 0).await.unwrap();
    for r in &world.robots {
        assert_eq!(
            r.last_sequence, rounds,
            "{}: every frame applied",
            r.robot_id
        );
    }
    // The field's robot limit is final: no pushback, the robot fails at once.
    let limit = c
        .register_robot(&RobotSpec {
            field_id: "busy".into(),
            robot_id: "one-too-many".into(),
            team: String::new(),
            localizer: proto::LocalizerKind::Mcl,
            initial_pose: None,
            ignore_modeled_ball: false,
        })
        .await;
    match limit {
        Err(locus_client::ClientError::Status(s)) => {
            assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
            assert!(
                s.metadata().get("grpc-retry-pushback-ms").is_none(),
                "{s:?}"
            );
        }
        other => panic!("the field's robot limit: {other:?}"),
    }
    server.stop().await.unwrap();
}
