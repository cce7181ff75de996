//! Monte-Carlo self-localization through the real gRPC API: a walking robot with a
//! scanning head (the simulator's percept model, one seed), and the paper's Experiment
//! C and kidnapping driven by `locus sim`'s scenario code over seeds 1–10. Table-1
//! noise correlated within each image (the paper's; not the simulator's default camera
//! noise, with which these sweeps do better: Experiment C median 0.054 m, all 10 within
//! 15 cm; the kidnapped robot back in all 10, median 0.8 s, on 2026-12-23).

use locus_client::frames::{Pose, normalize_angle, pose_from_estimate};
use locus_client::noise::{NoiseKind, NoiseModel};
use locus_client::sim::placements::quantile;
use locus_client::sim::report::Report;
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_client::{RobotSpec, proto};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::walker::frame;
use rand::SeedableRng;
use rand::rngs::StdRng;

const HZ: f64 = 30.0;
const FRAME_US: u64 = 33_333;

fn register(field: &str, id: &str) -> RobotSpec {
    RobotSpec {
        field_id: field.into(),
        robot_id: id.into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    }
}

fn pose_of(e: &proto::Estimate) -> (Pose, f64, i32) {
    let (pose, entropy) = pose_from_estimate(e);
    (pose, entropy, e.pose.unwrap().quality)
}

fn errors(est: &Pose, truth: &Pose) -> (f64, f64) {
    (
        (est.x - truth.x).hypot(est.y - truth.y),
        normalize_angle(est.theta - truth.theta).abs(),
    )
}

/// Walks a figure of a 0.8 m circle at 0.25 m/s, head panning ±50° every 2 s.
fn walk(t: f64) -> (Pose, f64) {
    let w = 0.25 / 0.8;
    let a = w * t;
    let pose = Pose {
        x: 0.8 * a.cos(),
        y: 0.8 * a.sin(),
        theta: normalize_angle(a + std::f64::consts::FRAC_PI_2),
    };
    let pan = 50f64.to_radians() * (std::f64::consts::PI * t).sin();
    (pose, pan)
}

#[tokio::test]
async fn walking_robot_localizes_within_10cm_and_5deg() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let map = c.get_field("default").await.unwrap().map.unwrap();
    c.register_robot(&register("default", "walker"))
        .await
        .unwrap();
    let mut s = c.open_frame_stream().await.unwrap();
    // LOCUS_SEED overrides the fixed seed, for sweeping many seeds by hand.
    let seed = std::env::var("LOCUS_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(41);
    let mut rng = StdRng::seed_from_u64(seed);
    let (mut sq_pos, mut sq_theta, mut n) = (0.0, 0.0, 0);
    let mut seen = 0usize;
    let mut prev = walk(0.0).0;
    let frames = (20.0 * HZ) as u64;
    for k in 1..=frames {
        let t = k as f64 / HZ;
        let (pose, pan) = walk(t);
        let f = frame(
            &map,
            "default",
            "walker",
            k,
            k * FRAME_US,
            &prev,
            &pose,
            pan,
            None,
            NoiseModel::default(),
            true,
            &mut rng,
        );
        seen += f.flags.len() + f.goals.len();
        let e = s.exchange(f).await.unwrap();
        prev = pose;
        if std::env::var("LOCUS_DEBUG").is_ok() && k % 15 == 0 {
            let (est, h, q) = pose_of(&e);
            let (dp, dt) = errors(&est, &pose);
            println!(
                "t={t:5.2} err {dp:.3} m {:.1}° H {h:.2} q {q} est ({:+.2},{:+.2},{:+.2}) truth ({:+.2},{:+.2},{:+.2})",
                dt.to_degrees(),
                est.x,
                est.y,
                est.theta,
                pose.x,
                pose.y,
                pose.theta
            );
        }
        // Converged after 5 s; RMSE over the remaining 15 s.
        if t > 5.0 {
            let (est, _, _) = pose_of(&e);
            let (dp, dt) = errors(&est, &pose);
            sq_pos += dp * dp;
            sq_theta += dt * dt;
            n += 1;
        }
    }
    let rmse_pos = (sq_pos / n as f64).sqrt();
    let rmse_theta = (sq_theta / n as f64).sqrt().to_degrees();
    println!(
        "walking robot: {:.1} landmarks/s seen, RMSE {:.3} m and {:.2}° after convergence",
        seen as f64 / 20.0,
        rmse_pos,
        rmse_theta
    );
    assert!(seen as f64 / 20.0 >= 2.0);
    assert!(rmse_pos <= 0.10, "position RMSE {rmse_pos:.3} m");
    assert!(rmse_theta <= 5.0, "heading RMSE {rmse_theta:.2}°");
    server.stop().await.unwrap();
}

/// Runs `scenario` through `locus sim`'s scenario code for each seed.
async fn sweep(
    scenario: Scenario,
    duration_s: f64,
    seeds: std::ops::RangeInclusive<u64>,
) -> Vec<Report> {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut out = Vec::new();
    for seed in seeds {
        let r = run(&SimOptions {
            duration_s: Some(duration_s),
            seed,
            noise: NoiseKind::Table1,
            // The sweep's numbers are those of the fixed field ids (no run tag).
            run_tag: Some(String::new()),
            ..SimOptions::new(server.url(), scenario)
        })
        .await
        .unwrap();
        out.push(r);
    }
    server.stop().await.unwrap();
    out
}

/// The median (the placements report's own quantile).
fn median(v: Vec<f64>) -> f64 {
    quantile(&v, 0.5).unwrap_or(f64::NAN)
}

/// The kidnap scenario (a walking robot carried 2 m and turned 90° halfway through
/// 10 s) over seeds 1–10; recovered means within 15 cm from then to the end.
///
/// Measured (2026-12-23): recovered in 9 of 10 after 2.5–5.0 s, median 4.18 s (seed 6
/// ends 0.150 m off); with the own-ball relation as a one-vertex polyline (the same
/// z² in f32, new particles blurred round) 8 of 10, median 4.2 s; before the MCL ball gate and the own-ball
/// relation's full covariance (2026-12-18): 10 of 10, 1.5–4.7 s, median 3.5 s. Against a release
/// server, 8 sweeps of seeds 1–10 each: 9.5 recovered on average, per-sweep medians
/// 2.5–4.1 s, as before (9.6, 1.7–4.2 s) — this sweep is one draw of that spread.
#[tokio::test]
async fn kidnapped_robot_recovers() {
    let reports = sweep(Scenario::Kidnap, 10.0, 1..=10).await;
    let mut recoveries = Vec::new();
    for (seed, r) in (1..).zip(&reports) {
        let robot = &r.main.robots[0];
        println!(
            "kidnap seed {seed:2}: recovered after {:?} s, final error {:.3} m, RMSE after {:.3} m",
            robot.convergence_s, robot.final_error_m, robot.pose_rmse_m
        );
        recoveries.push(robot.convergence_s.unwrap_or(f64::INFINITY));
    }
    let within = |t: f64| recoveries.iter().filter(|&&r| r <= t).count();
    let recovered = recoveries.iter().filter(|r| r.is_finite()).count();
    let m = median(recoveries.clone());
    println!(
        "kidnap: recovered in {recovered}/10, within 3 s in {}/10, within 5 s in {}/10, median {m:.2} s",
        within(3.0),
        within(5.0)
    );
    assert!(recovered >= 8, "recovered in {recovered} of 10");
    assert!(
        within(5.0) >= 8,
        "recovered within 5 s in {} of 10",
        within(5.0)
    );
    assert!(m <= 4.5, "median recovery {m:.2} s");
}

/// Experiment C (two robots, one flag each and the ball, not localized) over seeds
/// 1–10, 3 s: with the modeled ball r1 localizes; without it, it cannot.
///
/// Measured: with the modeled ball median 0.074 m, 7 of 10 within 15 cm (seed 9 ends
/// 2.3 m off), better than without in 9, at least 1 bit sharper in 7.
#[tokio::test]
async fn experiment_c_modeled_ball_improves_self_localization() {
    let reports = sweep(Scenario::ExperimentC, 3.0, 1..=10).await;
    let mut with_errors = Vec::new();
    let (mut better, mut sharper) = (0, 0);
    for (seed, r) in (1..).zip(&reports) {
        let base = r
            .baseline
            .as_ref()
            .expect("the run without the modeled ball");
        let (with, without) = (&r.main.robots[0], &base.robots[0]);
        assert_eq!(with.id, "r1");
        let (hw, hwo) = (
            with.final_entropy_bits.unwrap_or(f64::NAN),
            without.final_entropy_bits.unwrap_or(f64::NAN),
        );
        println!(
            "C seed {seed:2}: r1 {:.3} m / {hw:.2} bits with the modeled ball, {:.3} m / {hwo:.2} bits without",
            with.final_error_m, without.final_error_m
        );
        with_errors.push(with.final_error_m);
        better += usize::from(with.final_error_m < without.final_error_m);
        sharper += usize::from(hw + 1.0 <= hwo);
    }
    let m = median(with_errors.clone());
    let within = with_errors.iter().filter(|&&e| e < 0.15).count();
    println!(
        "C: median {m:.3} m with the modeled ball, {within}/10 within 15 cm, better in {better}/10, 1 bit sharper in {sharper}/10"
    );
    assert!(m <= 0.12, "median error with the modeled ball {m:.3} m");
    assert!(within >= 6, "within 15 cm in {within} of 10");
    assert!(
        better >= 8,
        "better with the modeled ball in {better} of 10"
    );
    assert!(sharper >= 6, "1 bit sharper in {sharper} of 10");
}
