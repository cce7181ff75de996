//! The paper's Experiments A and B through the real gRPC API, driven by the simulator
//! (`locus_client::sim::run`, the driver behind `locus sim experiment-a|experiment-b`):
//! two robots, each seeing one landmark and the ball, neither localized, with the
//! paper's Table-1 noise (correlated within each image) and again with the
//! simulator's default camera noise (edges quantized to the ERS-7's pixels). Every
//! seed's report carries the batch maximum-likelihood ball from the same frames
//! (`locus_client::sim::ml`, independent of the server), and each sweep asserts the
//! median of the final error over the ML's as well. The same frames go to a
//! PERCEPT_RELATIONS field and a BELIEF_MERGE field, so the two methods are compared on
//! identical input. Each experiment runs 1 s at the default 30 Hz (30 frames per
//! robot) for seeds 1–100, one after the other on one server (the four sweeps ~85 s in
//! release, most of it the ML), and the
//! assertions are over the distribution of the final estimates, not one seed: how
//! many seeds end with the ball (A) or a mode (B) near the truth, the median error,
//! how many keep the entropy at least 2 bits (and 1 bit) below BELIEF_MERGE, and how
//! many report the still ball still. Each share's threshold sits about three binomial
//! σ below its measured rate (each test's comment), so a change to the order of the
//! random draws does not flip it — at 20 seeds "18 of 20" on a rate of 90 % failed a
//! third of such changes — while a real loss does: with 500 instead of 1000 ball
//! particles A ended within 10 cm in 11 of seeds 1–20 (55 %), below the 70 % it
//! needs.

use locus_client::noise::NoiseKind;
use locus_client::sim::placements::quantile;
use locus_client::sim::report::Report;
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;

const SEEDS: std::ops::RangeInclusive<u64> = 1..=100;

/// One seed's final numbers: percept relations, and the belief-merge baseline.
struct Row {
    seed: u64,
    error_m: f64,
    speed_mps: f64,
    entropy_bits: f64,
    merge_entropy_bits: f64,
    merge_error_m: f64,
    modes: usize,
    nearest_mode_m: f64,
    /// The batch ML's ball error from the same frames, and this seed's final error
    /// over it.
    ml_error_m: f64,
    ratio_to_ml: f64,
}

impl Row {
    fn margin_bits(&self) -> f64 {
        self.merge_entropy_bits - self.entropy_bits
    }
}

fn row(r: &Report) -> Row {
    let b = &r.main.ball;
    let base = &r.baseline.as_ref().expect("belief merge baseline").ball;
    let seed = r.seed;
    let need = |v: Option<f64>, what: &str| {
        v.unwrap_or_else(|| panic!("seed {seed}: no {what} (the ball was never seen)"))
    };
    Row {
        seed,
        error_m: need(b.final_error_m, "ball error"),
        speed_mps: need(b.final_speed_mps, "ball speed"),
        entropy_bits: need(b.final_entropy_bits, "ball entropy"),
        merge_entropy_bits: need(base.final_entropy_bits, "belief merge entropy"),
        merge_error_m: need(base.final_error_m, "belief merge error"),
        modes: b.final_modes.unwrap_or(0),
        nearest_mode_m: b.final_nearest_mode_error_m.unwrap_or(f64::INFINITY),
        ml_error_m: r
            .ml_reference
            .as_ref()
            .map(|m| m.error_m)
            .unwrap_or_else(|| panic!("seed {seed}: no ML reference")),
        ratio_to_ml: need(
            r.ml_reference.as_ref().and_then(|m| m.ratio),
            "ratio to the ML",
        ),
    }
}

/// Runs `scenario` with `noise` for every seed of [`SEEDS`] on one server and prints
/// the table.
async fn sweep(scenario: Scenario, noise: NoiseKind) -> Vec<Row> {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut rows = Vec::new();
    for seed in SEEDS {
        let r = run(&SimOptions {
            duration_s: Some(1.0),
            seed,
            noise,
            // The sweep's numbers are those of the fixed field ids (no run tag): the
            // server seeds its filters from field ids.
            run_tag: Some(String::new()),
            ..SimOptions::new(server.url(), scenario)
        })
        .await
        .unwrap();
        assert_eq!(
            (
                r.main.method.as_str(),
                r.baseline.as_ref().unwrap().method.as_str()
            ),
            ("percept relations", "belief merge")
        );
        // Two robots, 30 frames each, to both fields.
        assert_eq!(r.frames, 2 * 30 * 2, "seed {seed}");
        rows.push(row(&r));
    }
    server.stop().await.unwrap();
    let ratios: Vec<f64> = rows.iter().map(|x| x.ratio_to_ml).collect();
    println!(
        "{} noise {}: final error / batch ML median {:.2}, p90 {:.2}; ML median {:.3} m",
        scenario.name(),
        noise.name(),
        median(ratios.clone()),
        quantile(&ratios, 0.9).unwrap_or(f64::NAN),
        median(rows.iter().map(|x| x.ml_error_m).collect()),
    );
    println!(
        "{} seed | relations: error m  speed m/s  entropy bits  modes  nearest m | merge: entropy bits  error m | margin bits | ML m  ratio",
        scenario.name()
    );
    for x in &rows {
        println!(
            "{:>12} {:>4} | {:>18.3} {:>10.3} {:>13.2} {:>6} {:>10.3} | {:>20.2} {:>8.3} | {:>11.2} | {:>5.3} {:>6.2}",
            "",
            x.seed,
            x.error_m,
            x.speed_mps,
            x.entropy_bits,
            x.modes,
            x.nearest_mode_m,
            x.merge_entropy_bits,
            x.merge_error_m,
            x.margin_bits(),
            x.ml_error_m,
            x.ratio_to_ml
        );
    }
    rows
}

/// The median (the placements report's own quantile).
fn median(v: Vec<f64>) -> f64 {
    quantile(&v, 0.5).unwrap_or(f64::NAN)
}

fn count(rows: &[Row], f: impl Fn(&Row) -> bool) -> usize {
    rows.iter().filter(|x| f(x)).count()
}

/// Asserts that the median over the seeds of the final ball error over the batch ML's
/// (from the same frames, the simulator's true noise model) is at most `most`.
fn ratio_to_ml_at_most(rows: &[Row], most: f64) {
    let m = median(rows.iter().map(|x| x.ratio_to_ml).collect());
    assert!(
        m <= most,
        "final error / batch ML: median {m:.2} over the seeds, wanted at most {most}"
    );
}

/// Asserts that `what` holds in at least `need` of the seeds.
fn at_least(rows: &[Row], need: usize, what: &str, f: impl Fn(&Row) -> bool) {
    let failing: Vec<u64> = rows.iter().filter(|x| !f(x)).map(|x| x.seed).collect();
    assert!(
        rows.len() - failing.len() >= need,
        "{what}: in {} of {} seeds, wanted at least {need}; failing seeds {failing:?}",
        rows.len() - failing.len(),
        rows.len()
    );
}

/// Experiment A: two robots in front of the two flags on the +y side, the ball between
/// them; each sees its flag and the ball (both within a 57° camera).
///
/// Measured over seeds 1–100 (1 s), with relation σ at the distances the hypothesis
/// implies: 81 end within 10 cm, 95 within 15 cm and all within 0.3 m, median
/// 0.067 m; the 2-bit entropy margin over BELIEF_MERGE holds in 92 and a 1-bit margin
/// in all, relations end nearer than merge in 97, and the still ball is reported below
/// 0.1 m/s in 98 and below 1 m/s in all. (Seeds 1–20 alone: 17 within 10 cm, median
/// 0.057 m; with Table 1's fixed σ 13 and 0.085 m.) A run with other random draws
/// (a vectorized normal generator, not kept): 75, 93, 0.069 m, 94, 94, 99. With the
/// ball KLD-sampled (2026-12-24, 500 particles once converged): 79, 96, 0.066 m,
/// margin 89, nearer 97, still 98.
#[tokio::test]
async fn experiment_a_two_flags() {
    let rows = sweep(Scenario::ExperimentA, NoiseKind::Table1).await;
    // Measured: median 0.75 (the batch ML's own median 0.099 m: with Table 1's
    // per-image distance scale it is not the bound the filter is held to).
    ratio_to_ml_at_most(&rows, 1.1);
    let n = rows.len();
    let median_error = median(rows.iter().map(|x| x.error_m).collect());
    println!(
        "A summary: {}/{n} within 10 cm, {}/{n} within 15 cm, median error {median_error:.3} m, \
         2-bit entropy margin in {}/{n}, nearer than merge in {}/{n}, still in {}/{n}",
        count(&rows, |x| x.error_m < 0.10),
        count(&rows, |x| x.error_m < 0.15),
        count(&rows, |x| x.margin_bits() >= 2.0),
        count(&rows, |x| x.error_m < x.merge_error_m),
        count(&rows, |x| x.speed_mps < 0.1),
    );
    at_least(&rows, 97, "ball within 0.3 m", |x| x.error_m < 0.3);
    at_least(&rows, 70, "ball within 10 cm", |x| x.error_m < 0.10);
    at_least(&rows, 88, "ball within 15 cm", |x| x.error_m < 0.15);
    assert!(
        median_error <= 0.08,
        "median ball error {median_error:.3} m"
    );
    at_least(&rows, 84, "entropy ≤ merge − 2 bits", |x| {
        x.margin_bits() >= 2.0
    });
    at_least(&rows, 97, "entropy ≤ merge − 1 bit", |x| {
        x.margin_bits() >= 1.0
    });
    at_least(&rows, 91, "nearer than belief merge", |x| {
        x.error_m < x.merge_error_m
    });
    // The ball lies still: scattered single-frame fixes must not make it roll.
    at_least(&rows, 93, "still ball below 0.1 m/s", |x| x.speed_mps < 0.1);
    at_least(&rows, 97, "still ball below 1 m/s", |x| x.speed_mps < 1.0);
}

/// Experiment B: one robot sees a flag and the ball, the other the sky-blue goal and
/// the ball. At most two modes remain and the truth is within 15 cm of one of them.
///
/// Measured over seeds 1–100 (1 s), with relation σ at the distances the hypothesis
/// implies: one or two modes in all, the nearest mode within 15 cm in all (median
/// 0.040 m), the dominant mode within 15 cm in 90 (where the loci cross twice, which
/// crossing weighs more is close to a coin toss in some seeds); the 2-bit margin holds
/// in 89 and a 1-bit margin in all, and the ball is reported below 0.1 m/s in all.
/// (Seeds 1–20 alone: dominant 19, margin 18, nearest median 0.048 m.) A run with
/// other random draws (a vectorized normal generator, not kept): nearest 99, dominant
/// 86, margin 96, still 98. With the ball KLD-sampled (2026-12-24, 500): nearest 99
/// (median 0.045 m), dominant 93, margin 89, still 100.
#[tokio::test]
async fn experiment_b_flag_and_goal() {
    let rows = sweep(Scenario::ExperimentB, NoiseKind::Table1).await;
    // Measured: median 0.73 (the ML's median 0.063 m).
    ratio_to_ml_at_most(&rows, 1.1);
    let n = rows.len();
    let median_nearest = median(rows.iter().map(|x| x.nearest_mode_m).collect());
    println!(
        "B summary: 1–2 modes in {}/{n}, nearest mode within 15 cm in {}/{n} (median \
         {median_nearest:.3} m), dominant within 15 cm in {}/{n}, 2-bit margin in {}/{n}, \
         still in {}/{n}",
        count(&rows, |x| (1..=2).contains(&x.modes)),
        count(&rows, |x| x.nearest_mode_m < 0.15),
        count(&rows, |x| x.error_m < 0.15),
        count(&rows, |x| x.margin_bits() >= 2.0),
        count(&rows, |x| x.speed_mps < 0.1),
    );
    at_least(&rows, 97, "one or two modes", |x| {
        (1..=2).contains(&x.modes)
    });
    at_least(&rows, 97, "nearest mode within 15 cm", |x| {
        x.nearest_mode_m < 0.15
    });
    assert!(
        median_nearest <= 0.10,
        "median nearest-mode error {median_nearest:.3} m"
    );
    at_least(&rows, 81, "dominant mode within 15 cm", |x| {
        x.error_m < 0.15
    });
    at_least(&rows, 80, "entropy ≤ merge − 2 bits", |x| {
        x.margin_bits() >= 2.0
    });
    at_least(&rows, 97, "entropy ≤ merge − 1 bit", |x| {
        x.margin_bits() >= 1.0
    });
    at_least(&rows, 95, "still ball below 0.1 m/s", |x| x.speed_mps < 0.1);
    at_least(&rows, 97, "still ball below 1 m/s", |x| x.speed_mps < 1.0);
}

/// Experiment A with the simulator's default camera noise (edges quantized to the
/// pixels, the flag distance from its width).
///
/// Measured over seeds 1–100 (2026-12-23): 97 within 10 cm, all within 15 cm,
/// median 0.048 m; the 2-bit margin over BELIEF_MERGE in all; still below 0.1 m/s
/// in 99.
#[tokio::test]
async fn experiment_a_with_camera_noise() {
    let rows = sweep(Scenario::ExperimentA, NoiseKind::Camera).await;
    // Measured: median 1.43, p90 3.07 (the ML's median 0.035 m).
    ratio_to_ml_at_most(&rows, 1.9);
    let median_error = median(rows.iter().map(|x| x.error_m).collect());
    println!("A camera: median error {median_error:.3} m");
    at_least(&rows, 91, "ball within 10 cm", |x| x.error_m < 0.10);
    at_least(&rows, 97, "ball within 15 cm", |x| x.error_m < 0.15);
    assert!(
        median_error <= 0.065,
        "median ball error {median_error:.3} m"
    );
    at_least(&rows, 94, "entropy ≤ merge − 2 bits", |x| {
        x.margin_bits() >= 2.0
    });
    at_least(&rows, 95, "still ball below 0.1 m/s", |x| x.speed_mps < 0.1);
}

/// Experiment B with camera noise.
///
/// Measured over seeds 1–100 (2026-12-23): the nearest mode within 15 cm in 95
/// (median 0.034 m), the dominant one in 72 — which of the two crossings of the loci
/// weighs more is a closer call with quantized post bearings than with Table 1's
/// noise (90) — and the 2-bit margin in 98; one or two modes in all, still below
/// 0.1 m/s in 98.
#[tokio::test]
async fn experiment_b_with_camera_noise() {
    let rows = sweep(Scenario::ExperimentB, NoiseKind::Camera).await;
    // Measured: median 1.37, p90 37.8 (the seeds whose dominant mode is the other
    // crossing; the ML's median 0.028 m).
    ratio_to_ml_at_most(&rows, 1.9);
    let median_nearest = median(rows.iter().map(|x| x.nearest_mode_m).collect());
    println!("B camera: median nearest-mode error {median_nearest:.3} m");
    at_least(&rows, 97, "one or two modes", |x| {
        (1..=2).contains(&x.modes)
    });
    at_least(&rows, 88, "nearest mode within 15 cm", |x| {
        x.nearest_mode_m < 0.15
    });
    assert!(
        median_nearest <= 0.08,
        "median nearest-mode error {median_nearest:.3} m"
    );
    at_least(&rows, 58, "dominant mode within 15 cm", |x| {
        x.error_m < 0.15
    });
    at_least(&rows, 93, "entropy ≤ merge − 2 bits", |x| {
        x.margin_bits() >= 2.0
    });
    at_least(&rows, 94, "still ball below 0.1 m/s", |x| x.speed_mps < 0.1);
}
