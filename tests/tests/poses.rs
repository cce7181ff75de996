//! `locus sim poses` against a real server: random self-localization trials (a robot
//! at a random pose, head scanning, walking and turning), the pose error after 1 s and
//! 3 s against the simulated truth, and the truth's NEES under the reported pose
//! covariance. 150 trials (50 of each kind), seed 7, fixed field ids so the server's
//! filters are seeded alike in every run.
//!
//! Measured with this setup (2026-12-23, the default camera noise): MCL without an
//! initial pose median 0.064 m after 1 s and 0.031 m / 0.4° after 3 s, 98 % within
//! χ²₃'s 3σ; MCL with an initial pose 0.025 m, 100 %; border EKF 0.028 m, 100 %
//! (seeds 1–4: 0.028–0.042, 0.024–0.032 and 0.022–0.038 m). The thresholds leave
//! about three binomial σ (shares of 50) or ~50 % (medians) for changes to the random
//! draws; Table-1 noise passes them too (seed 7: 0.050, 0.036, 0.028 m).

use locus_client::sim::poses::{PoseMethod, PoseStats, PosesReport, print_poses};
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;

const TRIALS: usize = 150;

fn stats(r: &PosesReport, method: PoseMethod, time_s: f64) -> &PoseStats {
    let g = r
        .groups
        .iter()
        .find(|g| g.method == method)
        .expect("a group per method");
    g.at.iter()
        .find(|s| (s.time_s - time_s).abs() < 1e-9)
        .expect("a snapshot at that time")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_walking_robots_localize_and_their_covariances_cover_the_truth() {
    let server = TestServer::start(ServerConfig::default()).await;
    let o = SimOptions {
        seed: 7,
        trials: Some(TRIALS),
        run_tag: Some(String::new()),
        ..SimOptions::new(server.url(), Scenario::Poses)
    };
    let report = run(&o).await.unwrap();
    let r = report.poses.as_ref().expect("a poses report");
    print_poses(r);

    // The harness: every trial of every localizer answered at both instants.
    assert_eq!(r.trials, TRIALS);
    for method in PoseMethod::ALL {
        let rows: Vec<_> = r.rows.iter().filter(|t| t.method == method).collect();
        assert_eq!(rows.len(), TRIALS / 3, "{method:?}");
        for t in rows {
            let [Some(early), Some(late)] = t.at[..] else {
                panic!("trial {} {method:?}: {:?}", t.trial, t.at);
            };
            assert!(
                late.time_s > 2.9 && early.time_s <= 1.0 + 1e-6,
                "{:?}",
                t.at
            );
        }
    }
    let json = serde_json::to_value(r).unwrap();
    assert!(json["groups"][0]["at"][1]["median_m"].is_number());

    // Global localization converges: worse after 1 s than after 3 s, and then close.
    let early = stats(r, PoseMethod::MclGlobal, 1.0);
    let late = stats(r, PoseMethod::MclGlobal, 3.0);
    assert!(
        late.median_m.unwrap() < early.median_m.unwrap(),
        "{early:?} {late:?}"
    );
    assert!(late.median_m.unwrap() <= 0.06, "{late:?}");
    assert!(late.heading_median_deg.unwrap() <= 2.0, "{late:?}");
    assert!(late.nees_within_3sigma.unwrap() >= 0.86, "{late:?}");
    // Tracking from a pose ± 0.1 m and both border localizers.
    for method in [
        PoseMethod::MclTracking,
        PoseMethod::BorderEkf,
        PoseMethod::BorderFixedGain,
    ] {
        let s = stats(r, method, 3.0);
        assert!(s.median_m.unwrap() <= 0.06, "{method:?}: {s:?}");
        assert!(s.heading_median_deg.unwrap() <= 2.0, "{method:?}: {s:?}");
    }
    // Covariances that are honest: the truth within 3σ in nearly every trial, and a
    // median NEES neither far above χ²₃'s 2.37 (too small) nor far below (too wide).
    for method in [PoseMethod::MclTracking, PoseMethod::BorderEkf] {
        for t in [1.0, 3.0] {
            let s = stats(r, method, t);
            assert!(
                s.nees_within_3sigma.unwrap() >= 0.9,
                "{method:?} {t}: {s:?}"
            );
            let median = s.nees_median.unwrap();
            assert!((0.3..=6.0).contains(&median), "{method:?} {t}: {s:?}");
        }
    }

    let mut c = server.client().await;
    let fields = c.list_fields().await.unwrap();
    assert_eq!(fields.len(), 1, "fields left behind: {fields:?}");
}
