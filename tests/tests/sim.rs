//! `locus sim` against a real server: every scenario briefly, with its report checked,
//! and the JSON, CSV and plot outputs.

use locus_client::sim::plot::{plot_size, write_plots};
use locus_client::sim::report::{Report, write_csv};
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::{TempDir, TestServer};
use std::time::Duration;

fn options(server: &TestServer, scenario: Scenario, duration_s: f64) -> SimOptions {
    SimOptions {
        duration_s: Some(duration_s),
        ..SimOptions::new(server.url(), scenario)
    }
}

fn ids(r: &Report) -> Vec<&str> {
    r.main.robots.iter().map(|x| x.id.as_str()).collect()
}

/// After a run only the default field is left, with no robots.
async fn assert_cleaned_up(server: &TestServer) {
    let mut c = server.client().await;
    let fields = c.list_fields().await.unwrap();
    let names: Vec<&str> = fields.iter().map(|f| f.field_id.as_str()).collect();
    assert_eq!(names, ["default"], "fields left behind");
    assert_eq!(fields[0].robot_count, 0, "robots left behind");
}

#[tokio::test]
async fn experiments_a_and_b_compare_relations_with_belief_merge() {
    let server = TestServer::start(ServerConfig::default()).await;
    for scenario in [Scenario::ExperimentA, Scenario::ExperimentB] {
        let r = run(&options(&server, scenario, 1.0)).await.unwrap();
        assert_eq!(r.scenario, scenario.name());
        assert_eq!(ids(&r), ["r1", "r2"]);
        // Two robots, 30 frames each, to both fields.
        assert_eq!(r.frames, 2 * 30 * 2);
        let base = r.baseline.as_ref().expect("belief merge baseline");
        assert_eq!(
            (r.main.method.as_str(), base.method.as_str()),
            ("percept relations", "belief merge")
        );
        let (h, hb) = (
            r.main.ball.final_entropy_bits.unwrap(),
            base.ball.final_entropy_bits.unwrap(),
        );
        println!(
            "{}: entropy {h:.2} vs {hb:.2} bits, error {:?} m",
            r.scenario, r.main.ball.final_error_m
        );
        assert!(
            h < hb,
            "{}: relations {h:.2} bits, merge {hb:.2} bits",
            r.scenario
        );
        // Which method ends nearer the ball varies by seed: ball_experiments.rs compares
        // the errors over seeds 1–20. One run only has to produce both.
        assert!(r.main.ball.final_error_m.is_some() && base.ball.final_error_m.is_some());
        assert_eq!(r.series.len(), 2);
        assert!(r.series[0].ball.len() >= 50);
        // The robots start without a pose and see one landmark each: not expected
        // to localize, and marked so.
        for rb in r.main.robots.iter().chain(&base.robots) {
            assert!(!rb.expected_to_converge, "{}: {}", r.scenario, rb.id);
        }
    }
    assert_cleaned_up(&server).await;
}

/// Over five runs (the server seeds its filters from the field ids, so each run tag is
/// another seed): r1 ends nearer the truth with the modeled ball in most runs, and its
/// belief is sharper by more than a bit at the median. One run alone varies (the
/// "without" entropy measured 2.9–5.1 bits), so no single run is asserted.
#[tokio::test]
async fn experiment_c_with_the_modeled_ball_localizes_r1_better() {
    let server = TestServer::start(ServerConfig::default()).await;
    let (mut nearer, mut with_bits, mut without_bits) = (0, Vec::new(), Vec::new());
    for tag in ["c1", "c2", "c3", "c4", "c5"] {
        let mut o = options(&server, Scenario::ExperimentC, 3.0);
        o.run_tag = Some(tag.into());
        let r = run(&o).await.unwrap();
        let base = r.baseline.as_ref().unwrap();
        let (with, without) = (&r.main.robots[0], &base.robots[0]);
        assert_eq!(with.id, "r1");
        assert!(with.expected_to_converge && !without.expected_to_converge);
        let (w, wo) = (
            with.final_entropy_bits.unwrap(),
            without.final_entropy_bits.unwrap(),
        );
        println!(
            "C ({tag}): r1 {:.3} m / {w:.2} bits with, {:.3} m / {wo:.2} bits without",
            with.final_error_m, without.final_error_m
        );
        nearer += usize::from(with.final_error_m < without.final_error_m);
        with_bits.push(w);
        without_bits.push(wo);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (w, wo) = (median(&mut with_bits), median(&mut without_bits));
    assert!(
        nearer >= 4,
        "nearer with the modeled ball in {nearer} of 5 runs"
    );
    assert!(
        w + 1.0 < wo,
        "median entropy {w:.2} bits with, {wo:.2} without"
    );
    assert_cleaned_up(&server).await;
}

#[tokio::test]
async fn match_and_free_runs_report_every_robot() {
    let server = TestServer::start(ServerConfig::default()).await;
    let r = run(&options(&server, Scenario::Match, 4.0)).await.unwrap();
    assert_eq!(r.main.robots.len(), 5);
    assert!(r.baseline.is_none());
    // Started at known poses with σ 0.1 m: they stay localized, over the whole run
    // (the report's `pose_rmse_m` counts only the time after the last error above
    // 15 cm, so it is small by construction).
    let series = r
        .series
        .iter()
        .find(|s| s.method == r.main.method)
        .expect("the method's series");
    assert_eq!(series.robots.len(), 5);
    for (id, rows) in &series.robots {
        assert!(rows.len() >= 30, "{id}: {} samples in 4 s", rows.len());
        let n = rows.len() as f64;
        let within = rows.iter().filter(|x| x.1 <= 0.15).count() as f64 / n;
        let rmse = (rows.iter().map(|x| x.1 * x.1).sum::<f64>() / n).sqrt();
        assert!(
            within >= 0.9 && rmse < 0.1,
            "{id}: {:.0} % of samples within 15 cm, RMSE {rmse:.3} m",
            100.0 * within
        );
    }
    assert!(r.main.ball.final_error_m.is_some(), "someone saw the ball");
    // The ball-tracking report: five scanning robots see the ball most of the time;
    // every answered frame with a ball estimate is counted once, seen or not; the
    // localized robots' own estimates (their pose and percept) are near the truth.
    let t = r.ball_tracking.as_ref().expect("a ball-tracking report");
    assert!(t.seen_share > 0.3, "{t:?}");
    assert!(
        t.seen.frames > 0 && t.seen.frames + t.unseen.frames <= r.frames,
        "{t:?}"
    );
    let single = t.best_single_robot.median_m.expect("a median");
    assert!(single < 0.3, "best single robot's median {single:.3} m");
    // Free: robots on the existing default field, with dropped and delayed frames.
    let mut o = options(&server, Scenario::Free, 3.0);
    o.robots = Some(3);
    o.drop_probability = 0.1;
    o.delay_probability = 0.1;
    // Two runs at once on the one field: each has robots of its own (ids with the
    // run's tag), neither touches the other's.
    let (r, other) = tokio::join!(run(&o), run(&o));
    let (r, other) = (r.unwrap(), other.unwrap());
    let numbered = |r: &Report| -> Vec<String> {
        ids(r)
            .iter()
            .map(|id| id.rsplit('-').next().unwrap_or("").to_string())
            .collect()
    };
    assert_eq!(numbered(&r), ["1", "2", "3"]);
    assert_eq!(numbered(&other), ["1", "2", "3"]);
    let prefix = |r: &Report| ids(r)[0].trim_end_matches('1').to_string();
    assert_ne!(
        prefix(&r),
        prefix(&other),
        "{:?} {:?}",
        ids(&r),
        ids(&other)
    );
    // About 10 % of 3 × 90 frames are dropped.
    assert!(r.frames > 200 && r.frames < 260, "{} frames", r.frames);
    assert_cleaned_up(&server).await;
}

#[tokio::test]
async fn kidnap_moves_the_robot_and_the_report_counts_from_it() {
    let server = TestServer::start(ServerConfig::default()).await;
    let r = run(&options(&server, Scenario::Kidnap, 6.0)).await.unwrap();
    let walker = &r.series[0].robots[0].1;
    let before = walker
        .iter()
        .filter(|x| x.0 > 2.0 && x.0 < 3.0)
        .map(|x| x.1)
        .fold(0.0, f64::max);
    let just_after = walker.iter().find(|x| x.0 > 3.0).map(|x| x.1).unwrap();
    println!(
        "kidnap: error before ≤ {before:.3} m, right after {just_after:.3} m, convergence {:?}",
        r.main.robots[0].convergence_s
    );
    assert!(before < 0.2, "localized before: {before:.3} m");
    assert!(
        just_after > 0.5,
        "the kidnapping moved the robot: {just_after:.3} m"
    );
    assert_cleaned_up(&server).await;
}

#[tokio::test]
async fn border_compares_ekf_with_fixed_gain_and_writes_json_csv_plots() {
    let server = TestServer::start(ServerConfig::default()).await;
    let r = run(&options(&server, Scenario::Border, 20.0))
        .await
        .unwrap();
    let base = r.baseline.as_ref().unwrap();
    assert_eq!(
        (r.main.method.as_str(), base.method.as_str()),
        ("ekf", "fixed gain")
    );
    // A Gaussian narrower than one cell has no histogram entropy to report: null,
    // not 0 bits.
    for rb in r.main.robots.iter().chain(&base.robots) {
        assert_ne!(rb.final_entropy_bits, Some(0.0), "{}", rb.id);
    }
    assert!(
        r.main.robots[0].pose_rmse_m < 0.15,
        "{:?}",
        r.main.robots[0]
    );
    assert!(
        r.main.ball.final_error_m.is_none(),
        "no ball on the walled field"
    );
    assert_cleaned_up(&server).await;

    // The documented JSON shape.
    let v = serde_json::to_value(&r).unwrap();
    for key in [
        "scenario",
        "seed",
        "method",
        "duration_s",
        "frames",
        "ball",
        "robots",
        "baseline",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    for key in [
        "rmse_m",
        "final_error_m",
        "convergence_s",
        "final_entropy_bits",
        "final_speed_mps",
        "final_modes",
        "final_nearest_mode_error_m",
    ] {
        assert!(v["ball"].get(key).is_some(), "ball.{key}");
    }
    for key in [
        "id",
        "pose_rmse_m",
        "heading_rmse_rad",
        "final_error_m",
        "convergence_s",
        "final_entropy_bits",
    ] {
        assert!(v["robots"][0].get(key).is_some(), "robots[0].{key}");
        assert!(
            v["baseline"]["robots"][0].get(key).is_some(),
            "baseline.robots[0].{key}"
        );
    }

    let dir = std::env::temp_dir().join(format!("locus-sim-test-{}", std::process::id()));
    write_csv(&r, &dir).unwrap();
    let csv = std::fs::read_to_string(dir.join("robots.csv")).unwrap();
    assert!(csv.starts_with("time_s,method,robot,error_m,heading_error_rad,entropy_bits\n"));
    assert_eq!(csv.lines().count(), 1 + 2 * 200);
    write_plots(&r, &dir).unwrap();
    let png = image::open(dir.join("border.png")).unwrap();
    assert_eq!((png.width(), png.height()), plot_size(&r));
    let svg = std::fs::read_to_string(dir.join("border.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("fixed gain"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibration_writes_a_config_the_server_loads() {
    use locus_client::noise::NoiseModel;
    use locus_client::sim::calibrate::{calibrate, to_toml};
    let c = calibrate(NoiseModel::default(), 5_000, 2);
    let config = ServerConfig::from_toml(&to_toml(&c, 5_000, 2)).expect("valid server config");
    let sm = config.sensor_model;
    assert!((sm.ball.angle_sigma_rad - c.ball.sigma.angle_sigma_rad).abs() < 1e-4);
    assert!((sm.flag_ball.distance_sigma_m - c.flag_ball.sigma.distance_sigma_m).abs() < 1e-3);
    assert_eq!(sm.ball.reference_distance_m, 1.5);
}

/// Two runs of the same scenario and seed at once: each has its own fields (run tags),
/// so neither deletes the other's, and both clean up.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_concurrent_runs_of_one_scenario_both_succeed() {
    let server = TestServer::start(ServerConfig::default()).await;
    let o = options(&server, Scenario::ExperimentA, 2.0);
    let (a, b) = tokio::join!(run(&o), run(&o));
    let (a, b) = (a.expect("first run"), b.expect("second run"));
    assert_eq!(a.frames, 2 * 60 * 2);
    assert_eq!(b.frames, a.frames);
    assert_cleaned_up(&server).await;
}

/// A server restart in the middle of a real-time run (4 s long, restarted once every
/// robot has sent a few frames): every robot's stream comes back
/// by itself (the store kept the field and robots), the run completes, and the report
/// counts the reconnects and the downtime.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_time_run_rides_out_a_server_restart() {
    let dir = TempDir::new("sim-restart");
    let mut config = ServerConfig::default();
    config.store.data_dir = dir.path().display().to_string();
    let server = TestServer::start(config.clone()).await;
    let addr = server.addr;
    let mut o = options(&server, Scenario::Match, 4.0);
    o.realtime = true;
    let run = tokio::spawn(async move { run(&o).await });
    // Stop the server once every robot streams (setup is not what this test is about).
    let mut c = server.client().await;
    let mut streaming = false;
    for _ in 0..400 {
        let fields = c.list_fields().await.unwrap();
        if let Some(f) = fields.iter().find(|f| f.field_id.starts_with("sim-match")) {
            let w = c.get_world(&f.field_id, 0).await.unwrap();
            if w.robots.len() == 5 && w.robots.iter().all(|r| r.frames >= 5) {
                streaming = true;
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    assert!(streaming, "the match's robots never streamed");
    drop(c);
    server.stop().await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let server = TestServer::start_at(addr, config).await;
    let r = run
        .await
        .unwrap()
        .expect("the run completes across the restart");
    println!(
        "{} reconnects, longest downtime {:.2} s",
        r.reconnects.reconnects, r.reconnects.max_downtime_s
    );
    assert_eq!(r.main.robots.len(), 5);
    assert!(
        r.reconnects.reconnects >= 5,
        "every robot reconnected: {:?}",
        r.reconnects
    );
    assert!(
        r.reconnects.max_downtime_s >= 0.4,
        "the server was away 0.5 s: {:?}",
        r.reconnects
    );
    assert_cleaned_up(&server).await;
}
