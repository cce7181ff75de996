//! `locus fuzz` end to end: 10^5 seeded hostile frames against the real server on
//! 127.0.0.1:0; no broken stream, no non-finite answer, only documented statuses.

use locus_client::ConnectOptions;
use locus_client::fuzz::{FuzzConfig, run_fuzz};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use std::time::Duration;

fn config(server: String, frames: u64) -> FuzzConfig {
    FuzzConfig {
        connection: ConnectOptions::new(&server, Duration::from_secs(5)),
        frames,
        seed: 7,
        streams: 8,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hundred_thousand_fuzzed_frames_get_only_documented_answers() {
    // The per-peer rate limit lifted: the one-off PushFrame calls all come from
    // 127.0.0.1, and on a fast host its default would refuse them as RESOURCE_EXHAUSTED
    // (a documented status, so they would pass unseen without reaching validation).
    let mut unlimited = ServerConfig::default();
    unlimited.limits.requests_per_s_per_peer = 1e6;
    unlimited.limits.request_burst_per_peer = 1_000_000;
    let server = TestServer::start(unlimited).await;
    let report = run_fuzz(&config(server.url(), 100_000)).await.unwrap();
    println!(
        "{} frames in {:.1} s: {:?}",
        report.frames, report.elapsed_s, report.by_status
    );
    assert_eq!(report.frames, 100_000);
    assert!(!report.failed(), "{:#?}", report);
    // The generator reaches both sides: accepted frames and refused ones.
    assert!(
        report.by_status.get("OK").copied().unwrap_or(0) > 10_000,
        "{report:?}"
    );
    assert!(
        report
            .by_status
            .get("INVALID_ARGUMENT")
            .copied()
            .unwrap_or(0)
            > 10_000,
        "{report:?}"
    );
    // The fuzz field is gone again; the server still serves.
    let mut c = server.client().await;
    let ids: Vec<_> = c
        .list_fields()
        .await
        .unwrap()
        .into_iter()
        .map(|f| f.field_id)
        .collect();
    assert_eq!(ids, ["default"]);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn fuzz_refuses_addresses_other_than_loopback() {
    let e = run_fuzz(&config("http://192.168.1.20:50051".into(), 10))
        .await
        .unwrap_err();
    assert!(e.to_string().contains("loopback"), "{e}");
}
