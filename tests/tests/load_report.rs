//! `locus load`'s measurements of the server around the frames: the bare Health/Check
//! ceiling over its whole window and a health prober during the load. Health is not
//! rate limited, so with a per-peer limit far below the calls made both see every
//! check answered; the prober checks at its period for the whole run.

use locus_client::ConnectOptions;
use locus_client::load::{HEALTH_PROBE_PERIOD, LoadConfig, run_load};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use std::time::Duration;

#[tokio::test]
async fn the_ceiling_and_the_health_prober_see_every_check_answered_under_a_rate_limit() {
    let mut config = ServerConfig::default();
    // The run's own calls (field, robots, streams, cleanup) fit the burst; thousands
    // of health checks would not, were they counted.
    config.limits.requests_per_s_per_peer = 5.0;
    config.limits.request_burst_per_peer = 30;
    let server = TestServer::start(config).await;
    let duration = Duration::from_secs(2);
    let cfg = LoadConfig {
        connection: ConnectOptions::new(&server.url(), Duration::from_secs(5)),
        fields: 1,
        robots_per_field: 2,
        rate_hz: 20.0,
        duration,
        connections: 1,
        field_prefix: "probe-".into(),
        give_up_after: Duration::from_secs(5),
        server_pid: None,
        ceiling_duration: Duration::from_millis(500),
        percepts_per_frame: locus_client::load::DEFAULT_PERCEPTS_PER_FRAME,
        clocks: locus_client::load::RobotClocks::Independent { seed: 1 },
        warmup: Duration::ZERO,
    };
    let r = run_load(&cfg).await.expect("the run");
    assert_eq!(r.robots_failed, 0, "{r:?}");
    assert!(r.frames > 0, "{r:?}");
    // Two callers for 0.5 s answer far more than the limit's 5/s + burst would allow.
    assert_eq!(r.ceiling_failures, 0, "{r:?}");
    assert!(r.ceiling_per_s > 100.0, "{r:?}");
    assert_eq!(r.health_failures, 0, "{r:?}");
    // It checked all along the run: at most one check a period (a slow check delays
    // the next), and far more than a handful even on a loaded machine.
    let most = duration.as_secs_f64() / HEALTH_PROBE_PERIOD.as_secs_f64() + 2.0;
    assert!(
        r.health_checks >= 10 && r.health_checks as f64 <= most,
        "{} checks, at most {most}: {r:?}",
        r.health_checks
    );
    assert!(r.health_p50_us > 0 && r.health_p50_us <= r.health_p99_us);
    assert!(r.health_p99_us <= r.health_max_us);
    server.stop().await.unwrap();
}

/// A run with a warm-up: the frames due before it are reported apart, the measured
/// window holds at most one frame per robot per period of its length (each robot's
/// frames are due at its first frame + k periods, late ones skipped, so neither
/// robots that start late nor slow answers add frames), and its rate is taken over
/// the window alone. Aligned clocks and independent ones alike.
#[tokio::test]
async fn the_warm_up_is_reported_apart_and_the_window_holds_its_frames() {
    use locus_client::load::RobotClocks;
    let server = TestServer::start(ServerConfig::default()).await;
    let (robots, rate, warmup, duration) = (4, 20.0, 0.5, 1.0);
    for clocks in [RobotClocks::Independent { seed: 3 }, RobotClocks::Aligned] {
        let cfg = LoadConfig {
            connection: ConnectOptions::new(&server.url(), Duration::from_secs(5)),
            fields: 2,
            robots_per_field: robots / 2,
            rate_hz: rate,
            duration: Duration::from_secs_f64(duration),
            connections: 1,
            field_prefix: "window-".into(),
            give_up_after: Duration::from_secs(5),
            server_pid: None,
            ceiling_duration: Duration::ZERO,
            percepts_per_frame: locus_client::load::DEFAULT_PERCEPTS_PER_FRAME,
            clocks,
            warmup: Duration::from_secs_f64(warmup),
        };
        let r = run_load(&cfg).await.expect("the run");
        assert_eq!((r.robots_failed, r.errors), (0, 0), "{r:?}");
        let per_window = (robots as f64 * rate * duration).round() as u64;
        let per_warmup = (robots as f64 * rate * warmup).round() as u64;
        assert!(r.frames > 0 && r.frames <= per_window, "{clocks:?}: {r:?}");
        assert!(
            r.warmup_frames > 0 && r.warmup_frames <= per_warmup,
            "{clocks:?}: {r:?}"
        );
        assert!(r.elapsed_s > 0.0 && r.elapsed_s <= duration, "{r:?}");
        assert!((r.frames_per_s - r.frames as f64 / r.elapsed_s).abs() < 1e-9);
        assert_eq!(r.clocks, clocks);
        assert_eq!(r.warmup_s, warmup);
    }
    server.stop().await.unwrap();
}
