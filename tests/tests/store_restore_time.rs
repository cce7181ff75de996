//! Measurement, not a check (ignored by default): how long a server takes from start
//! to answering ListFields with 1, 100 and 1,000 stored fields, each with two
//! registered MCL robots (no frames). Run it on a release build:
//!
//! `cargo test --release -p locus-tests --test store_restore_time -- --ignored --nocapture`

use locus_client::{RobotSpec, proto};
use locus_server::config::ServerConfig;
use locus_tests::{TempDir, TestServer};
use std::time::Instant;

async fn fill(server: &TestServer, fields: usize) {
    let mut c = server.client().await;
    for f in 0..fields {
        let id = format!("f{f}");
        c.create_field(
            &id,
            "four-legged-2005",
            proto::BallFusionMode::PerceptRelations,
        )
        .await
        .unwrap();
        for r in 0..2 {
            c.register_robot(&RobotSpec {
                field_id: id.clone(),
                robot_id: format!("r{r}"),
                team: "blue".into(),
                localizer: proto::LocalizerKind::Mcl,
                initial_pose: Some(proto::PoseWithSigma {
                    pose: Some(proto::Pose2 {
                        x: 0.5 * r as f64,
                        y: 0.0,
                        theta: 0.0,
                    }),
                    sigma_xy: 0.1,
                    sigma_theta: 0.1,
                }),
                ignore_modeled_ball: false,
            })
            .await
            .unwrap();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement: run with --ignored --nocapture on a release build"]
async fn restore_time_for_1_100_and_1000_fields() {
    for n in [1usize, 100, 1000] {
        let dir = TempDir::new("restore-time");
        let mut config = ServerConfig::default();
        config.store.data_dir = dir.path().display().to_string();
        config.fields.clear();
        let server = TestServer::start(config.clone()).await;
        fill(&server, n).await;
        let addr = server.addr;
        server.stop().await.unwrap();
        let size = std::fs::metadata(dir.path().join("locus.redb")).map_or(0, |m| m.len());

        let started = Instant::now();
        let server = TestServer::start_at(addr, config).await;
        let mut c = server.client().await;
        let fields = c.list_fields().await.unwrap();
        let elapsed = started.elapsed();
        assert_eq!(fields.len(), n);
        assert!(fields.iter().all(|f| f.robot_count == 2));
        println!(
            "restore {n:>4} fields ({} robots, store {:.1} MB): {:.1} ms to the first ListFields",
            2 * n,
            size as f64 / 1e6,
            elapsed.as_secs_f64() * 1e3
        );
        server.stop().await.unwrap();
    }
}
