//! Border-line localization through the real API: a robot on the walled field drives
//! a 2-minute zigzag route at 10 Hz with drifting odometry; every frame is rendered,
//! its border lines extracted, and sent to an EKF robot and a fixed-gain robot alike.
//! Two crashes jump the true pose by 30 cm and 20° without the odometry noticing.

use locus_client::lines::run::{BorderRun, run_border};
use locus_client::proto;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;

#[tokio::test]
async fn border_robot_stays_within_10cm_3deg_and_recovers_from_crashes() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    c.create_field(
        "walled",
        "middle-size-2001",
        proto::BallFusionMode::PerceptRelations,
    )
    .await
    .unwrap();
    let seed = std::env::var("LOCUS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let report = run_border(&mut c, &BorderRun::standard("walled", seed))
        .await
        .unwrap();
    println!(
        "{} of {} frames with border lines",
        report.frames_with_lines, report.frames
    );
    for (name, t) in [("EKF", &report.ekf), ("fixed gain", &report.fixed_gain)] {
        println!(
            "{name:>10}: RMSE {:.3} m, {:.2}°; recovery {:?} s; final error {:.3} m, entropy {:.2} bits",
            t.rmse_m,
            t.heading_rmse_rad.to_degrees(),
            t.recovery_s,
            t.final_error_m,
            t.final_entropy_bits
        );
    }
    if std::env::var_os("LOCUS_DEBUG").is_some() {
        for (e, f) in report
            .ekf
            .errors
            .iter()
            .zip(&report.fixed_gain.errors)
            .step_by(10)
        {
            println!(
                "t {:5.1} ekf {:.3} m {:5.2}° fixed {:.3} m {:5.2}°",
                e.0,
                e.1,
                e.2.to_degrees(),
                f.1,
                f.2.to_degrees()
            );
        }
    }
    let ekf = &report.ekf;
    assert!(ekf.rmse_m <= 0.10, "RMSE {:.3} m", ekf.rmse_m);
    assert!(ekf.heading_rmse_rad <= 3f64.to_radians());
    assert_eq!(ekf.recovery_s.len(), 2);
    for r in &ekf.recovery_s {
        assert!(r.is_some_and(|s| s <= 3.0), "recovery {r:?}");
    }
    server.stop().await.unwrap();
}
