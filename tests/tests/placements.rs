//! `locus sim placements` against a real server: the harness itself is checked (every
//! trial has an ML fix, the ML is right when the noise is tiny, the filter/ML ratios
//! are finite, the JSON parses). The server's accuracy is printed, not asserted: the
//! distance-aware sensor model that is to meet the targets is not in yet.

use locus_client::noise::NoiseKind;
use locus_client::sim::placements::{PlacementsReport, print_placements, quantile};
use locus_client::sim::report::Report;
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;

fn options(server: &TestServer, noise: NoiseKind, noise_scale: f64, trials: usize) -> SimOptions {
    SimOptions {
        seed: 7,
        noise,
        noise_scale,
        trials: Some(trials),
        // Fixed field ids (no run tag): the server seeds its filters from them.
        run_tag: Some(String::new()),
        ..SimOptions::new(server.url(), Scenario::Placements)
    }
}

fn placements(r: &Report) -> &PlacementsReport {
    r.placements.as_ref().expect("a placements report")
}

fn check_harness(p: &PlacementsReport, trials: usize) {
    assert_eq!(p.trials, trials);
    assert_eq!(p.rows.len(), trials);
    for row in &p.rows {
        assert!(row.ml_error_m.is_some(), "trial {}: no ML fix", row.trial);
        assert!(row.ml_solutions >= 1);
        for m in [&row.relations, &row.merge] {
            assert!(m.available, "trial {}: no ball estimate", row.trial);
            let ratio = m.ratio_to_ml.expect("a filter/ML ratio");
            assert!(
                ratio.is_finite() && ratio >= 0.0,
                "trial {}: ratio {ratio}",
                row.trial
            );
        }
    }
    assert_eq!(p.methods.len(), 2);
    let json = serde_json::to_string(p).unwrap();
    let back: PlacementsReport = serde_json::from_str(&json).unwrap();
    assert_eq!(back.rows.len(), trials);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(v["methods"][0]["unique"]["median_m"].is_number() || p.methods[0].unique.trials == 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ml_reference_is_right_when_the_noise_is_tiny() {
    let server = TestServer::start(ServerConfig::default()).await;
    for noise in [NoiseKind::Table1, NoiseKind::Camera] {
        let r = run(&options(&server, noise, 0.01, 20)).await.unwrap();
        let p = placements(&r);
        print_placements(p);
        check_harness(p, 20);
        // The ML's nearest minimum is the truth (its best may be the other crossing
        // of an ambiguous trial).
        let nearest: Vec<f64> = p.rows.iter().filter_map(|x| x.ml_nearest_error_m).collect();
        let median = quantile(&nearest, 0.5).unwrap();
        assert!(median < 0.01, "{noise:?}: ML median {median} m");
        let unique: Vec<f64> = p
            .rows
            .iter()
            .filter(|x| !x.ambiguous)
            .filter_map(|x| x.ml_error_m)
            .collect();
        assert!(
            quantile(&unique, 0.5).is_none_or(|m| m < 0.01),
            "{noise:?}: unique ML median {unique:?}"
        );
    }
    let mut c = server.client().await;
    let fields = c.list_fields().await.unwrap();
    assert_eq!(fields.len(), 1, "fields left behind");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_distribution_at_the_default_noise_is_printed() {
    let server = TestServer::start(ServerConfig::default()).await;
    for noise in [NoiseKind::Table1, NoiseKind::Camera] {
        let r = run(&options(&server, noise, 1.0, 20)).await.unwrap();
        let p = placements(&r);
        check_harness(p, 20);
        print_placements(p);
        let ml: Vec<f64> = p.rows.iter().filter_map(|x| x.ml_nearest_error_m).collect();
        // The ML's own accuracy is the harness's yardstick: it must be sane.
        assert!(quantile(&ml, 0.5).unwrap() < 0.3, "{noise:?}: ML {ml:?}");
    }
}
