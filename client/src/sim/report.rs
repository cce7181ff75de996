//! The accuracy report of a simulation: per-robot pose error and the ball error over
//! time, RMSE after convergence, convergence time, final entropies — for the method
//! under test and, where a scenario compares two, for the baseline.
//!
//! JSON (`locus sim --json`): one object
//! `{scenario, seed, method, duration_s, frames, ball, robots, baseline}` where `ball`
//! is `{rmse_m, final_error_m, convergence_s, final_entropy_bits, final_speed_mps,
//! final_modes, final_nearest_mode_error_m}` (null where the field has no ball
//! estimate; the `final_*` values are of the last estimate), `robots` is a list of
//! `{id, pose_rmse_m, heading_rmse_rad, final_error_m, convergence_s,
//! final_entropy_bits, expected_to_converge}` (`final_entropy_bits` null for the
//! border localizers, whose Gaussian belief has no histogram entropy;
//! `expected_to_converge` false for a robot that cannot localize by design, such as
//! Experiment A's robots: no initial pose and one flag in view), and
//! `baseline` is `{method, ball, robots}` of the same shape, or null. Errors in m and
//! rad, times in s, entropies in bits. Converged means the error stays at most
//! 0.15 m (robots) or 0.10 m (ball) to the end, counted from the scenario's last
//! disturbance (a kidnapping or crash); RMSE is over the frames after convergence.

use super::ball_tracking::{BallTracking, tracking_lines};
use super::engine::Sample;
use super::placements::{PlacementsReport, print_placements, write_placements_csv};
use super::poses::{PosesReport, print_poses, write_poses_csv};
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// A robot counts as converged while its position error is at most this, m.
pub const POSE_CONVERGED_M: f64 = 0.15;
/// The ball counts as converged while its error is at most this, m.
pub const BALL_CONVERGED_M: f64 = 0.10;

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BallReport {
    pub rmse_m: Option<f64>,
    pub final_error_m: Option<f64>,
    pub convergence_s: Option<f64>,
    pub final_entropy_bits: Option<f64>,
    /// The estimated ball speed, m/s.
    pub final_speed_mps: Option<f64>,
    /// The number of ball modes, and the distance from the truth to the nearest, m.
    pub final_modes: Option<usize>,
    pub final_nearest_mode_error_m: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RobotReport {
    pub id: String,
    pub pose_rmse_m: f64,
    pub heading_rmse_rad: f64,
    pub final_error_m: f64,
    pub convergence_s: Option<f64>,
    /// None where the localizer has no histogram entropy to give (the border
    /// localizers' Gaussian belief, for which the server sends 0).
    pub final_entropy_bits: Option<f64>,
    /// False for a robot that cannot localize by design in this scenario (no initial
    /// pose, one landmark in view): "never converged" is then expected.
    pub expected_to_converge: bool,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MethodReport {
    pub method: String,
    pub ball: BallReport,
    pub robots: Vec<RobotReport>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    pub frames: usize,
    #[serde(flatten)]
    pub main: MethodReport,
    pub baseline: Option<MethodReport>,
    /// Time series behind the numbers (for --csv and --plot), per method.
    #[serde(skip)]
    pub series: Vec<MethodSeries>,
    /// Disturbances the plots mark: (time s, what), e.g. a kick or a kidnapping.
    #[serde(skip)]
    pub events: Vec<(f64, String)>,
    /// The placements scenario's trials and distribution (its JSON is this alone).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub placements: Option<PlacementsReport>,
    /// The poses scenario's trials and distribution (its JSON is this alone).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub poses: Option<PosesReport>,
    /// What riding out server outages cost the robots' streams.
    pub reconnects: crate::reconnect::ReconnectStats,
    /// How the method under test's ball followed the ball in play (None without a
    /// ball estimate).
    pub ball_tracking: Option<BallTracking>,
    /// The batch maximum-likelihood ball from the same frames (scenarios whose robots
    /// and ball stand still: the experiments).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ml_reference: Option<MlReference>,
}

/// The best fix of a still ball any estimator could reach from the frames the robots
/// sent: a batch maximum-likelihood over the ball and every robot's pose with the
/// simulator's true noise model (`ml`, independent of the server), against the final
/// ball of each compared method.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MlReference {
    /// Error of the ML's best minimum, and of its minimum nearest the truth, m.
    pub error_m: f64,
    pub nearest_error_m: f64,
    /// Distinct minima within the search's margin (two: the loci cross twice).
    pub minima: usize,
    /// The method under test's final ball error / `error_m`, and the baseline's.
    pub ratio: Option<f64>,
    pub baseline_ratio: Option<f64>,
}

/// Error and entropy over time of one method.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MethodSeries {
    pub method: String,
    /// (t, error m, entropy bits) of the ball.
    pub ball: Vec<(f64, f64, f64)>,
    /// Per robot: id and its rows.
    pub robots: Vec<(String, Vec<PoseRow>)>,
}

/// (t s, position error m, heading error rad, entropy bits).
pub type PoseRow = (f64, f64, f64, f64);

/// Time from `from` until the error stays at most `bound` to the end; None if it
/// never does (or there are no samples after `from`).
pub fn convergence(series: &[(f64, f64)], from: f64, bound: f64) -> Option<f64> {
    let after: Vec<&(f64, f64)> = series.iter().filter(|s| s.0 >= from).collect();
    let last_bad = after.iter().rposition(|s| s.1 > bound);
    let first_good = match last_bad {
        None => 0,
        Some(i) if i + 1 < after.len() => i + 1,
        Some(_) => return None,
    };
    after.get(first_good).map(|s| (s.0 - from).max(0.0))
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

/// The series and summary of method `m` from the engine's samples. `disturbed_at`: the
/// time of the scenario's last disturbance (convergence is counted from it).
pub fn method_report(
    samples: &[Sample],
    m: usize,
    method: &str,
    robot_ids: &[String],
    expected_to_converge: &[bool],
    disturbed_at: f64,
) -> (MethodReport, MethodSeries) {
    let mine: Vec<&Sample> = samples.iter().filter(|s| s.method == m).collect();
    // The latest sample with a ball estimate (the one `ball.last()` is of).
    let last_ball = mine
        .iter()
        .filter(|s| s.ball_error_m.is_some())
        .max_by(|a, b| a.time_s.total_cmp(&b.time_s));
    let mut ball: Vec<(f64, f64, f64)> = mine
        .iter()
        .filter_map(|s| Some((s.time_s, s.ball_error_m?, s.ball_entropy_bits?)))
        .collect();
    ball.sort_by(|a, b| a.0.total_cmp(&b.0));
    let ball_errors: Vec<(f64, f64)> = ball.iter().map(|b| (b.0, b.1)).collect();
    let ball_conv = convergence(&ball_errors, disturbed_at, BALL_CONVERGED_M);
    let ball_report = BallReport {
        rmse_m: (!ball.is_empty()).then(|| {
            let from = disturbed_at + ball_conv.unwrap_or(0.0);
            rms(ball.iter().filter(|b| b.0 >= from).map(|b| b.1))
        }),
        final_error_m: ball.last().map(|b| b.1),
        convergence_s: ball_conv,
        final_entropy_bits: ball.last().map(|b| b.2),
        final_speed_mps: last_ball.and_then(|s| s.ball_speed_mps),
        final_modes: last_ball.and_then(|s| s.ball_modes),
        final_nearest_mode_error_m: last_ball.and_then(|s| s.ball_nearest_mode_error_m),
    };
    let mut robots = Vec::new();
    let mut robot_series = Vec::new();
    for (r, id) in robot_ids.iter().enumerate() {
        let s: Vec<PoseRow> = mine
            .iter()
            .filter(|s| s.robot == r)
            .map(|s| {
                (
                    s.time_s,
                    s.pose_error_m,
                    s.heading_error_rad,
                    s.pose_entropy_bits,
                )
            })
            .collect();
        let errors: Vec<(f64, f64)> = s.iter().map(|x| (x.0, x.1)).collect();
        let conv = convergence(&errors, disturbed_at, POSE_CONVERGED_M);
        let from = disturbed_at + conv.unwrap_or(0.0);
        let after: Vec<&PoseRow> = s.iter().filter(|x| x.0 >= from).collect();
        robots.push(RobotReport {
            id: id.clone(),
            pose_rmse_m: rms(after.iter().map(|x| x.1)),
            heading_rmse_rad: rms(after.iter().map(|x| x.2)),
            final_error_m: s.last().map_or(0.0, |x| x.1),
            convergence_s: conv,
            final_entropy_bits: s.last().map(|x| x.3),
            expected_to_converge: expected_to_converge.get(r).copied().unwrap_or(true),
        });
        robot_series.push((id.clone(), s));
    }
    (
        MethodReport {
            method: method.into(),
            ball: ball_report,
            robots,
        },
        MethodSeries {
            method: method.into(),
            ball,
            robots: robot_series,
        },
    )
}

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or("–".into(), |x| format!("{x:.3}{unit}"))
}

/// The rows of the summary table: label, method, RMSE, heading RMSE, final error,
/// convergence time, final entropy, note. "–" where there is nothing to report.
pub fn table_rows(r: &Report) -> Vec<[String; 8]> {
    let mut rows = Vec::new();
    for m in std::iter::once(&r.main).chain(r.baseline.as_ref()) {
        if m.ball.final_error_m.is_some() {
            rows.push([
                "ball".into(),
                m.method.clone(),
                opt(m.ball.rmse_m, " m"),
                "–".into(),
                opt(m.ball.final_error_m, " m"),
                opt(m.ball.convergence_s, " s"),
                opt(m.ball.final_entropy_bits, " bits"),
                String::new(),
            ]);
        }
        for rb in &m.robots {
            let note = match (rb.convergence_s, rb.expected_to_converge) {
                (None, false) => "not expected to localize",
                (Some(_), false) => "localized (not expected)",
                (None, true) => "did not converge",
                (Some(_), true) => "",
            };
            rows.push([
                format!("robot {}", rb.id),
                m.method.clone(),
                format!("{:.3} m", rb.pose_rmse_m),
                format!("{:.2}°", rb.heading_rmse_rad.to_degrees()),
                format!("{:.3} m", rb.final_error_m),
                opt(rb.convergence_s, " s"),
                opt(rb.final_entropy_bits, " bits"),
                note.into(),
            ]);
        }
    }
    rows
}

/// The summary table for the terminal.
pub fn print_table(r: &Report) {
    if let Some(p) = &r.placements {
        print_placements(p);
        return;
    }
    if let Some(p) = &r.poses {
        print_poses(p);
        return;
    }
    println!(
        "scenario {} (seed {}): {:.1} s, {} frames",
        r.scenario, r.seed, r.duration_s, r.frames
    );
    if r.reconnects.reconnects > 0 || r.reconnects.pushbacks > 0 {
        println!(
            "reconnects {} (re-registered {}), longest downtime {:.2} s, {} frames sent again after an overload pushback",
            r.reconnects.reconnects,
            r.reconnects.reregistrations,
            r.reconnects.max_downtime_s,
            r.reconnects.pushbacks
        );
    }
    let header = [
        "",
        "method",
        "RMSE",
        "heading",
        "final",
        "converged",
        "entropy",
        "",
    ]
    .map(String::from);
    let rows = table_rows(r);
    let mut width = [0usize; 8];
    for row in std::iter::once(&header).chain(&rows) {
        for (w, c) in width.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    for row in std::iter::once(&header).chain(&rows) {
        let mut line = String::new();
        for (i, (c, w)) in row.iter().zip(width).enumerate() {
            let pad = " ".repeat(w - c.chars().count());
            // Labels and methods left-aligned, numbers right-aligned.
            if i < 2 || i == 7 {
                line.push_str(&format!("{c}{pad}  "));
            } else {
                line.push_str(&format!("{pad}{c}  "));
            }
        }
        println!("{}", line.trim_end());
    }
    if let Some(t) = &r.ball_tracking {
        for line in tracking_lines(t) {
            println!("{line}");
        }
    }
    if let Some(ml) = &r.ml_reference {
        let ratio = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.2}"));
        println!(
            "batch ML from the same frames: ball {:.3} m ({} minima, the nearest {:.3} m); final ball error / ML: {} {}, {} {}",
            ml.error_m,
            ml.minima,
            ml.nearest_error_m,
            r.main.method,
            ratio(ml.ratio),
            r.baseline.as_ref().map_or("", |b| b.method.as_str()),
            ratio(ml.baseline_ratio),
        );
    }
}

/// Writes `ball.csv` and `robots.csv` (one row per estimate) into `dir`; for the
/// placements scenario `trials.csv` (one row per trial and fusion mode).
pub fn write_csv(r: &Report, dir: &Path) -> std::io::Result<()> {
    if let Some(p) = &r.placements {
        return write_placements_csv(p, dir);
    }
    if let Some(p) = &r.poses {
        return write_poses_csv(p, dir);
    }
    std::fs::create_dir_all(dir)?;
    let mut ball = std::fs::File::create(dir.join("ball.csv"))?;
    writeln!(ball, "time_s,method,error_m,entropy_bits")?;
    let mut robots = std::fs::File::create(dir.join("robots.csv"))?;
    writeln!(
        robots,
        "time_s,method,robot,error_m,heading_error_rad,entropy_bits"
    )?;
    for s in &r.series {
        for b in &s.ball {
            writeln!(ball, "{:.4},{},{:.5},{:.4}", b.0, s.method, b.1, b.2)?;
        }
        for (id, rows) in &s.robots {
            for x in rows {
                writeln!(
                    robots,
                    "{:.4},{},{},{:.5},{:.5},{:.4}",
                    x.0, s.method, id, x.1, x.2, x.3
                )?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn convergence_is_from_the_last_bad_sample() {
        let s = [
            (0.0, 1.0),
            (1.0, 0.05),
            (2.0, 0.3),
            (3.0, 0.05),
            (4.0, 0.02),
        ];
        assert_eq!(convergence(&s, 0.0, 0.1), Some(3.0));
        assert_eq!(convergence(&s, 2.5, 0.1), Some(0.5));
        assert_eq!(convergence(&[(0.0, 1.0), (1.0, 0.5)], 0.0, 0.1), None);
        assert_eq!(convergence(&[(0.0, 0.01)], 0.0, 0.1), Some(0.0));
    }
}
