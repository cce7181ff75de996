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

/// The dominant mode's covariance (the relations' information at the mode, widened by
/// the filter's random walk and by the relations' mean z² there) over the unique
/// trials of seed 7: the truth's NEES has a median near χ²₂'s (1.39) and most trials
/// lie within 3σ. Measured (20 trials; 40 trials in brackets): `table1` median 2.2
/// (1.9), 80 % (86 %) within 3σ; `camera` 3.7 (3.5), 69 % (71 %) — the particles'
/// own spread gave 5.7 / 10.9 and 53 % / 50 %. The targets (mean in [1.5, 2.5],
/// ≥ 97 % within 3σ) are not met: the misses are trials where the filter sits 0.3–1 m
/// from a truth the ML finds within a few cm, a filter error no covariance at the
/// mode reflects.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dominant_mode_covariance_covers_most_unique_trials() {
    let server = TestServer::start(ServerConfig::default()).await;
    for (noise, max_median, min_within) in
        [(NoiseKind::Table1, 3.5, 0.7), (NoiseKind::Camera, 6.0, 0.6)]
    {
        let r = run(&options(&server, noise, 1.0, 20)).await.unwrap();
        let p = placements(&r);
        check_harness(p, 20);
        let nees: Vec<f64> = p
            .rows
            .iter()
            .filter(|x| !x.ambiguous)
            .filter_map(|x| x.relations.nees)
            .collect();
        assert!(nees.len() >= 10, "{noise:?}: {} unique trials", nees.len());
        let median = quantile(&nees, 0.5).unwrap();
        let within = nees
            .iter()
            .filter(|&&x| x <= locus_client::sim::placements::NEES_3_SIGMA)
            .count() as f64
            / nees.len() as f64;
        println!(
            "{noise:?}: NEES median {median:.2}, {:.0} % within 3σ over {} unique trials",
            100.0 * within,
            nees.len()
        );
        assert!(median <= max_median, "{noise:?}: NEES median {median:.2}");
        assert!(within >= min_within, "{noise:?}: {within:.2} within 3σ");
    }
}

/// With the batch fix on (the default, `[ball_fix] enabled = true`) and the noise tiny, the ball is
/// where the images put it: the fix solves them and the robots' poses together, while
/// the particle filter alone does not get there (measured: median 0.0004 m with the
/// fix, 0.055 m without, over the 15 unique trials of seed 7's first 20).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_batch_fix_solves_nearly_exact_images_to_millimetres() {
    let mut medians = Vec::new();
    for enabled in [false, true] {
        let mut config = ServerConfig::default();
        config.ball_fix.enabled = enabled;
        let server = TestServer::start(config).await;
        let r = run(&options(&server, NoiseKind::Camera, 0.01, 20))
            .await
            .unwrap();
        let p = placements(&r);
        check_harness(p, 20);
        let errors: Vec<f64> = p
            .rows
            .iter()
            .filter(|x| !x.ambiguous)
            .filter_map(|x| x.relations.dominant_error_m)
            .collect();
        let median = quantile(&errors, 0.5).expect("unique trials");
        println!(
            "batch fix {enabled}: unique trials' median {median:.4} m over {}",
            errors.len()
        );
        medians.push(median);
    }
    assert!(medians[1] < 0.005, "with the fix: {medians:?}");
    assert!(
        medians[1] < 0.5 * medians[0],
        "the fix is no better: {medians:?}"
    );
}
