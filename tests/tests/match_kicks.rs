//! The match (`locus sim match`: five walking robots, the ball kicked every 4 s) over
//! seeds 1–10 against two real servers: one with the batch fix's kick hypothesis
//! (`[ball_fix] kicks`, the default), one without. The first second after a kick is
//! where the fused ball lost most (the filters took the kicked ball for still); with
//! the kick hypothesis it must be clearly nearer there, and no worse over the match.
//! The frames reach each server in varying order, so single runs of a seed differ;
//! the assertions are on medians over the ten seeds.

use locus_client::sim::ball_tracking::BallTracking;
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;

/// The ten seeds' ball tracking against a fresh server of `config`.
async fn matches(config: ServerConfig) -> Vec<BallTracking> {
    let server = TestServer::start(config).await;
    let mut out = Vec::new();
    for seed in 1..=10 {
        let options = SimOptions {
            seed,
            ..SimOptions::new(server.url(), Scenario::Match)
        };
        let report = run(&options).await.expect("the match runs");
        out.push(
            report
                .ball_tracking
                .expect("a match reports its ball tracking"),
        );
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
async fn the_kick_hypothesis_follows_a_kicked_ball_sooner() {
    let with = matches(ServerConfig::default()).await;
    let mut config = ServerConfig::default();
    config.ball_fix.kicks = false;
    let without = matches(config).await;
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
    // From two seconds after a kick on the ball lies still again: the fused ball is
    // nearer than the best single robot's own estimate by the median.
    let settled = |runs: &[BallTracking]| {
        median(
            runs.iter()
                .filter_map(|t| t.after_kick.iter().find(|p| p.to_s.is_none()))
                .filter_map(|p| Some(p.fused.median_m? / p.best_single_robot.median_m?))
                .collect(),
        )
    };
    let ratio = settled(&with);
    assert!(ratio < 0.7, "2 s on: fused / best single robot {ratio:.2}");
}
