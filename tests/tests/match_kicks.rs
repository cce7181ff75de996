//! The match (`locus sim match`: five walking robots, the ball kicked every 4 s) over
//! seeds 1–10 against two real servers: one with the batch fix's kick hypothesis
//! (`[ball_fix] kicks`, the default), one without. The first second after a kick is
//! where the fused ball lost most (the filters took the kicked ball for still); with
//! the kick hypothesis it must be clearly nearer there, and no worse over the match.
//! Runs of one seed differ (the server's timing enters through frame ages and
//! batching), so the assertions are on medians over the ten seeds. Twenty 20 s
//! matches: about 40 s in the dev profile. Ignored by default: on a loaded host the
//! in-process match's timing shifts enough to change the result (a CI run with a
//! compile beside it: 0.235 m with kicks against 0.243 m without in the 0.5–1.0 s
//! phase, where a quiet host gives 0.12–0.17 against 0.22–0.32 m); like the speed
//! benchmarks it is run by hand on a quiet host:
//! `cargo test -p locus-tests --test match_kicks -- --ignored --nocapture`. The
//! deterministic unit tests of the kick hypothesis (`ball::batch_fix`,
//! `ball::fusion`) run always.

use locus_client::sim::ball_tracking::BallTracking;
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;

/// Seeds 1–10's ball tracking against two fresh servers, `a` and `b`, each seed run on
/// both in turn (the host's speed drifts; alternating keeps that out of the
/// comparison).
async fn matches(a: ServerConfig, b: ServerConfig) -> (Vec<BallTracking>, Vec<BallTracking>) {
    let servers = [TestServer::start(a).await, TestServer::start(b).await];
    let mut out = (Vec::new(), Vec::new());
    for seed in 1..=10 {
        for (k, server) in servers.iter().enumerate() {
            let options = SimOptions {
                seed,
                ..SimOptions::new(server.url(), Scenario::Match)
            };
            let report = run(&options).await.expect("the match runs");
            let tracking = report
                .ball_tracking
                .expect("a match reports its ball tracking");
            if k == 0 {
                out.0.push(tracking);
            } else {
                out.1.push(tracking);
            }
        }
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The median over the seeds of the fused ball's median in the phase starting
/// `from_s` after a kick.
fn phase_median(runs: &[BallTracking], from_s: f64) -> f64 {
    median(
        runs.iter()
            .filter_map(|t| t.after_kick.iter().find(|p| p.from_s == from_s))
            .filter_map(|p| p.fused.median_m)
            .collect(),
    )
}

/// The median over the seeds of the seen frames' p90.
fn seen_p90(runs: &[BallTracking]) -> f64 {
    median(runs.iter().filter_map(|t| t.seen.p90_m).collect())
}

#[tokio::test]
#[ignore = "timing-sensitive accuracy benchmark: run by hand on a quiet host"]
async fn the_kick_hypothesis_follows_a_kicked_ball_sooner() {
    let mut no_kicks = ServerConfig::default();
    no_kicks.ball_fix.kicks = false;
    let (with, without) = matches(ServerConfig::default(), no_kicks).await;
    let (w, wo) = (phase_median(&with, 0.5), phase_median(&without, 0.5));
    let (p_w, p_wo) = (seen_p90(&with), seen_p90(&without));
    for from_s in [0.0, 0.5, 1.0, 2.0] {
        eprintln!(
            "{from_s} s after a kick on: fused median {:.3} m with kicks, {:.3} m without",
            phase_median(&with, from_s),
            phase_median(&without, from_s)
        );
    }
    eprintln!("seen p90 {p_w:.3} m with kicks, {p_wo:.3} m without");
    // Measured: 0.11–0.14 m with, 0.17–0.27 m without (release servers, fifteen
    // runs each); 0.125 / 0.258 and 0.174 / 0.218 m in this test.
    assert!(
        w <= 0.2 && w <= 0.9 * wo,
        "{w:.3} m with kicks against {wo:.3} m without"
    );
    // Over the match: 0.22–0.26 m with, 0.26–0.31 m without; runs of one server
    // spread by up to 0.06 m.
    assert!(
        p_w <= p_wo + 0.03,
        "seen p90 {p_w:.3} m with kicks, {p_wo:.3} m without"
    );
    // From two seconds after a kick on the ball lies still again, and the kick
    // hypothesis must not cost it (0.030–0.036 m with, 0.027–0.035 m without).
    let (settled, settled_without) = (phase_median(&with, 2.0), phase_median(&without, 2.0));
    assert!(
        settled <= 1.25 * settled_without,
        "2 s on: {settled:.3} m with kicks, {settled_without:.3} m without"
    );
}
