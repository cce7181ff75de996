//! How well the shared ball follows a ball in play (`locus sim match`, and every
//! scenario with a ball): the share of time some robot saw the ball, the fused ball's
//! error while the ball was seen recently and while not, a reference any fusion
//! should beat — the best single robot's own estimate (its estimated pose and its own
//! ball percept) — and how soon after a kick the ball is back.
//!
//! Definitions (all over the answered frames of one method, in capture-time order):
//! - *seen*: some robot's frame within the last `SEEN_WINDOW_S` (its own included)
//!   had a ball percept;
//! - *best single robot*: at a seen frame, the smallest error among the robots' latest
//!   own estimates inside that window, each measured against the true ball at its own
//!   capture time (an oracle pick: no robot could know which one is best);
//! - *recovery after a kick*: from the first frame after the kick in which a robot
//!   sees the ball to the first answered frame whose ball error is at most
//!   `RECOVERED_M` (None if that does not happen before the next kick or the end);
//! - *after a kick*: the seen frames again, by the time since the last kick at or
//!   before them (`KICK_PHASES_S`; frames before the first kick are in none), the fused ball
//!   and the best single robot at the same frames. A kicked ball rolls on while the
//!   filters take it for still, and a sighting counts for `SEEN_WINDOW_S` after it
//!   while the ball rolls out of view: this is where the seen frames' tail is.

use super::engine::Sample;
use super::placements::{quantile, share};
use serde::Serialize;

/// A sighting counts for this long, s.
pub const SEEN_WINDOW_S: f64 = 0.5;
/// Where the phases after a kick begin, s since the kick (the last one open-ended).
pub(crate) const KICK_PHASES_S: [f64; 4] = [0.0, 0.5, 1.0, 2.0];
/// The ball is back after a kick when its error is at most this, m.
pub const RECOVERED_M: f64 = 0.2;

/// Error distribution over a set of frames, m.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    pub frames: usize,
    pub median_m: Option<f64>,
    pub p90_m: Option<f64>,
    /// Share of the frames with an error of at most `RECOVERED_M`.
    pub within_0_2_m: Option<f64>,
}

impl ErrorStats {
    fn of(errors: &[f64]) -> Self {
        Self {
            frames: errors.len(),
            median_m: quantile(errors, 0.5),
            p90_m: quantile(errors, 0.9),
            within_0_2_m: share(errors, |e| e <= RECOVERED_M),
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BallTracking {
    /// Share of the answered frames at which the ball was seen (see the module doc).
    pub seen_share: f64,
    /// The fused ball while seen, and while not.
    pub seen: ErrorStats,
    pub unseen: ErrorStats,
    /// The best single robot's own estimate at the same seen frames.
    pub best_single_robot: ErrorStats,
    /// Share of the seen frames at which the fused ball was at least as near the
    /// truth as the best single robot's own estimate.
    pub fused_at_least_as_good: Option<f64>,
    /// Per kick: seconds from the first sighting after it until the ball is back
    /// within `RECOVERED_M` (null: not back before the next kick or the end).
    pub recoveries_s: Vec<Option<f64>>,
    /// The seen frames by the time since the last kick (empty without kicks).
    pub after_kick: Vec<KickPhase>,
}

/// The seen frames from `from_s` to `to_s` (null: on) after the last kick.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct KickPhase {
    pub from_s: f64,
    pub to_s: Option<f64>,
    pub fused: ErrorStats,
    /// The best single robot's own estimate at the same frames (a seen frame always
    /// has one: a sighting is an own ball percept).
    pub best_single_robot: ErrorStats,
}

/// The phase after the last of `kicks` at or before `t` that `t` is in, with
/// `PHASE_SLACK_S` at the phases' starts: 0.7 − 0.2 is 0.49999999999999994 in f64.
fn kick_phase(kicks: &[f64], t: f64) -> Option<usize> {
    let last = kicks
        .iter()
        .copied()
        .filter(|&k| k <= t)
        .max_by(f64::total_cmp)?;
    KICK_PHASES_S
        .iter()
        .rposition(|&from| t - last + PHASE_SLACK_S >= from)
}

/// Slack of a phase's start, s (far below a frame's period).
const PHASE_SLACK_S: f64 = 1e-9;

/// The ball-tracking report of method `method` from the engine's samples; `kicks`:
/// the kick times, s.
pub fn ball_tracking(samples: &[Sample], method: usize, kicks: &[f64]) -> Option<BallTracking> {
    let mut mine: Vec<&Sample> = samples.iter().filter(|s| s.method == method).collect();
    mine.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    if !mine.iter().any(|s| s.ball_error_m.is_some()) {
        return None;
    }
    // Sightings in time order: (time, robot, own estimate's error).
    let sightings: Vec<(f64, usize, Option<f64>)> = mine
        .iter()
        .filter(|s| s.own_ball_error_m.is_some())
        .map(|s| (s.time_s, s.robot, s.own_ball_error_m))
        .collect();
    let mut seen_errors = Vec::new();
    let mut unseen_errors = Vec::new();
    let mut single_errors = Vec::new();
    let (mut compared, mut fused_wins) = (0usize, 0usize);
    let mut seen_frames = 0usize;
    let mut phases: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); KICK_PHASES_S.len()];
    for s in &mine {
        // The sightings in [t − window, t] (they are in time order).
        let from = sightings.partition_point(|w| w.0 < s.time_s - SEEN_WINDOW_S);
        let to = sightings.partition_point(|w| w.0 <= s.time_s);
        let window = sightings[from..to.max(from)].iter();
        let mut latest: Vec<(f64, usize, Option<f64>)> = Vec::new();
        for w in window {
            match latest.iter_mut().find(|l| l.1 == w.1) {
                Some(l) if l.0 <= w.0 => *l = *w,
                Some(_) => {}
                None => latest.push(*w),
            }
        }
        let seen = !latest.is_empty();
        seen_frames += usize::from(seen);
        let best_single = latest.iter().filter_map(|l| l.2).min_by(f64::total_cmp);
        let Some(e) = s.ball_error_m else { continue };
        if !seen {
            unseen_errors.push(e);
            continue;
        }
        seen_errors.push(e);
        let phase = kick_phase(kicks, s.time_s).map(|k| &mut phases[k]);
        if let Some((fused, single)) = phase {
            fused.push(e);
            single.extend(best_single);
        }
        if let Some(b) = best_single {
            single_errors.push(b);
            compared += 1;
            fused_wins += usize::from(e <= b);
        }
    }
    let recoveries_s = kicks
        .iter()
        .enumerate()
        .map(|(i, &k)| {
            let until = kicks.get(i + 1).copied().unwrap_or(f64::INFINITY);
            let first_seen = sightings.iter().find(|w| w.0 >= k && w.0 < until)?.0;
            mine.iter()
                .filter(|s| s.time_s >= first_seen && s.time_s < until)
                .find(|s| s.ball_error_m.is_some_and(|e| e <= RECOVERED_M))
                .map(|s| s.time_s - first_seen)
        })
        .collect();
    Some(BallTracking {
        seen_share: seen_frames as f64 / mine.len().max(1) as f64,
        seen: ErrorStats::of(&seen_errors),
        unseen: ErrorStats::of(&unseen_errors),
        best_single_robot: ErrorStats::of(&single_errors),
        fused_at_least_as_good: (compared > 0).then(|| fused_wins as f64 / compared as f64),
        recoveries_s,
        after_kick: if kicks.is_empty() {
            Vec::new()
        } else {
            phases
                .iter()
                .enumerate()
                .map(|(k, (fused, single))| KickPhase {
                    from_s: KICK_PHASES_S[k],
                    to_s: KICK_PHASES_S.get(k + 1).copied(),
                    fused: ErrorStats::of(fused),
                    best_single_robot: ErrorStats::of(single),
                })
                .collect()
        },
    })
}

/// The lines `print_table` shows for a ball-tracking report.
pub fn tracking_lines(t: &BallTracking) -> Vec<String> {
    let m = |v: Option<f64>| v.map_or("–".into(), |x| format!("{x:.3} m"));
    let share = |v: Option<f64>| v.map_or("–".into(), |x| format!("{:.0} %", 100.0 * x));
    let stats = |name: &str, s: &ErrorStats| {
        format!(
            "  {name}: {} frames, median {}, p90 {}, within {RECOVERED_M} m {}",
            s.frames,
            m(s.median_m),
            m(s.p90_m),
            share(s.within_0_2_m)
        )
    };
    let back: Vec<f64> = t.recoveries_s.iter().flatten().copied().collect();
    let phases = t.after_kick.iter().map(|p| {
        let span = p
            .to_s
            .map_or(format!("{:.1} s on", p.from_s), |to| format!("{:.1}–{to:.1} s", p.from_s));
        format!(
            "  seen {span} after a kick: {} frames, fused median {}, p90 {}; best single robot median {}, p90 {}",
            p.fused.frames,
            m(p.fused.median_m),
            m(p.fused.p90_m),
            m(p.best_single_robot.median_m),
            m(p.best_single_robot.p90_m)
        )
    });
    let mut lines = vec![
        format!(
            "ball tracking: seen (by some robot in the last {SEEN_WINDOW_S} s) at {:.0} % of the frames",
            100.0 * t.seen_share
        ),
        stats("fused ball while seen", &t.seen),
        stats("fused ball while unseen", &t.unseen),
        stats(
            "best single robot's own estimate while seen",
            &t.best_single_robot,
        ),
        format!(
            "  fused at least as near as the best single robot at {} of the seen frames",
            share(t.fused_at_least_as_good)
        ),
        format!(
            "  after {} kicks: back within {RECOVERED_M} m in {} of them, median {} s after the first sighting, {} within 0.5 s",
            t.recoveries_s.len(),
            back.len(),
            quantile(&back, 0.5).map_or("–".into(), |x| format!("{x:.2}")),
            back.iter().filter(|x| **x <= 0.5).count()
        ),
    ];
    lines.extend(phases);
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, robot: usize, error: f64, seen: Option<f64>) -> Sample {
        Sample {
            time_s: t,
            method: 0,
            robot,
            pose_error_m: 0.0,
            heading_error_rad: 0.0,
            pose_entropy_bits: 0.0,
            pose_nees: None,
            ball_error_m: Some(error),
            ball_entropy_bits: Some(0.0),
            ball_speed_mps: None,
            ball_modes: None,
            ball_nearest_mode_error_m: None,
            own_ball_error_m: seen,
        }
    }

    #[test]
    fn seen_windows_the_best_single_robot_and_recoveries_follow_the_definitions() {
        // Robot 0 sees the ball at 0.0 (own error 0.10) and 0.1 (0.30); robot 1 at 0.2
        // (0.05). Nobody from 0.3 on; a kick at 1.0, robot 1 sees it at 1.2 and the
        // fused ball is back within 0.2 m at 1.5.
        let s = vec![
            sample(0.0, 0, 0.08, Some(0.10)),
            sample(0.1, 0, 0.20, Some(0.30)),
            sample(0.2, 1, 0.04, Some(0.05)),
            sample(0.6, 0, 0.06, None),
            sample(0.9, 1, 0.50, None),
            sample(1.1, 0, 0.90, None),
            sample(1.2, 1, 0.70, Some(0.02)),
            sample(1.5, 0, 0.15, None),
        ];
        let t = ball_tracking(&s, 0, &[1.0]).expect("a ball");
        // Seen: 0.0, 0.1, 0.2, 0.6 (0.1 and 0.2 within 0.5 s), 1.2, 1.5 → 6 of 8.
        assert!((t.seen_share - 6.0 / 8.0).abs() < 1e-12);
        assert_eq!(t.seen.frames, 6);
        assert_eq!(t.unseen.frames, 2);
        assert!((t.unseen.median_m.expect("a median") - 0.7).abs() < 1e-12);
        // Best single robot: 0.10; robot 0's latest at 0.1 is 0.30 → 0.30; at 0.2
        // min(0.30, 0.05); at 0.6 the same; at 1.2 and 1.5 robot 1's 0.02.
        assert_eq!(t.best_single_robot.frames, 6);
        assert_eq!(t.best_single_robot.median_m, Some(0.05));
        // Fused at least as near: 0.08 ≤ 0.10, 0.20 ≤ 0.30, 0.04 ≤ 0.05; 0.06, 0.70,
        // 0.15 are not.
        assert_eq!(t.fused_at_least_as_good, Some(0.5));
        assert_eq!(t.recoveries_s.len(), 1);
        assert!((t.recoveries_s[0].expect("back") - 0.3).abs() < 1e-12);
        assert_eq!(t.seen.p90_m, Some(0.70));
        // After the kick at 1.0: 1.2 (0.2 s, seen) and 1.5 (0.5 s, seen); the frames
        // before it are in no phase.
        let counts: Vec<usize> = t.after_kick.iter().map(|p| p.fused.frames).collect();
        assert_eq!(counts, vec![1, 1, 0, 0]);
        assert_eq!(t.after_kick[0].fused.median_m, Some(0.70));
        assert_eq!(t.after_kick[1].fused.median_m, Some(0.15));
        assert_eq!(t.after_kick[1].best_single_robot.median_m, Some(0.02));
        let spans: Vec<(f64, Option<f64>)> =
            t.after_kick.iter().map(|p| (p.from_s, p.to_s)).collect();
        assert_eq!(
            spans,
            vec![
                (0.0, Some(0.5)),
                (0.5, Some(1.0)),
                (1.0, Some(2.0)),
                (2.0, None)
            ]
        );
        let lines = tracking_lines(&t);
        assert!(
            lines.iter().any(|l| l
                == "  seen 0.5–1.0 s after a kick: 1 frames, fused median 0.150 m, p90 0.150 m; \
                    best single robot median 0.020 m, p90 0.020 m"),
            "{lines:#?}"
        );
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with("  seen 2.0 s on after a kick: 0 frames"))
        );
    }

    #[test]
    fn frames_fall_in_the_phase_after_the_last_kick_before_them() {
        let kicks = [1.0, 4.0];
        assert_eq!(kick_phase(&kicks, 0.9), None);
        assert_eq!(kick_phase(&kicks, 1.0), Some(0));
        assert_eq!(kick_phase(&kicks, 1.49), Some(0));
        assert_eq!(kick_phase(&kicks, 1.5), Some(1));
        assert_eq!(kick_phase(&kicks, 2.2), Some(2));
        assert_eq!(kick_phase(&kicks, 3.9), Some(3));
        // The second kick starts the phases again, in whatever order the kicks come.
        assert_eq!(kick_phase(&kicks, 4.3), Some(0));
        assert_eq!(kick_phase(&[4.0, 1.0], 4.3), Some(0));
        assert_eq!(kick_phase(&kicks, 9.0), Some(3));
        // A start that f64 subtraction misses by an ulp.
        assert_eq!(kick_phase(&[0.2], 0.7), Some(1));
        assert_eq!(kick_phase(&kicks, f64::NAN), None);
        assert!(
            ball_tracking(&[sample(0.0, 0, 0.1, Some(0.1))], 0, &[])
                .expect("a ball")
                .after_kick
                .is_empty()
        );
    }

    #[test]
    fn a_kick_never_seen_again_has_no_recovery_and_no_ball_no_report() {
        let s = vec![sample(0.0, 0, 0.1, Some(0.1)), sample(2.0, 0, 0.1, None)];
        let t = ball_tracking(&s, 0, &[1.0]).expect("a ball");
        assert_eq!(t.recoveries_s, vec![None]);
        let mut none = s.clone();
        none.iter_mut().for_each(|x| x.ball_error_m = None);
        assert!(ball_tracking(&none, 0, &[]).is_none());
    }
}
