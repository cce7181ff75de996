//! A kick within the window: the kicked path solved at a few kick times and refined
//! between them.

use super::*;

/// The times before the fix's time (its newest image's) a kick is tried at, s. None sooner: the few
/// images after a kick 0.15 s back let its unknowns fit a per-image noise offset
/// (Table-1 placements, seed 1: 12 trials changed, one 0.03 → 0.23 m), and a ball
/// rolled for 0.15 s is rarely yet beyond its percepts' noise.
const KICK_BEFORE_S: [f64; 4] = [0.25, 0.4, 0.55, 0.75];

/// A kick is tried when the newest percepts put the ball this far from the still
/// fix, and taken only when the kicked ball rolled this far since, m.
const KICK_MIN_MOVE_M: f64 = 0.1;

/// Parabola steps that refine the kick time between the times tried.
const KICK_REFINEMENTS: usize = 2;

/// Images a kick needs before it: the window's oldest reaches at least this much
/// further back than the kick, s.
const KICK_MIN_BEFORE_S: f64 = 0.05;

/// Degrees of freedom a still fit needs before a kick is tried: a few images
/// leave a kick's four unknowns free to fit their noise.
const KICK_MIN_DOF: usize = 10;

/// A kicked fix is kept when its χ², in units of its χ² per degree of freedom where
/// that exceeds 1, is this much below the still or rolling one's: χ²₃'s 99.3 %
/// quantile (a heading and a stop time more than the still ball's, and the kick
/// time searched).
pub(super) const KICK_CHI2: f64 = 12.0;

impl FixProblem {
    /// The best fix of a ball kicked within the window (at one of `KICK_BEFORE_S`
    /// with images before it, or refined between the best and its neighbours) that
    /// rolled at least `KICK_MIN_MOVE_M` since. Tried when the still fit has
    /// `KICK_MIN_DOF` and the robots' newest percepts, seen from the still fix's
    /// poses, put the ball (the mean of those within the latest kick time tried)
    /// more than `KICK_MIN_MOVE_M` from where the
    /// still fix has it, or the still fit's χ² lies beyond 2σ of its distribution:
    /// it starts rolling from the still fix's place to where they saw it.
    pub(super) fn solve_kicked(&self, still: &BallFix) -> Option<BallFix> {
        if still.dof < KICK_MIN_DOF {
            return None;
        }
        let mut seen = Vec2::zeros();
        let mut count = 0.0;
        for (robot, pose) in self.robots.iter().zip(&still.poses) {
            // A sighting from before the latest kick tried would pull the mean back.
            if let Some((at, _, _)) = robot
                .newest_ball_from(pose)
                .filter(|(_, _, dt_s)| *dt_s >= -KICK_BEFORE_S[0])
            {
                seen += at;
                count += 1.0;
            }
        }
        let seen_now = seen / count;
        if count == 0.0 || !seen_now.iter().all(|v| v.is_finite()) {
            return None;
        }
        let moved = seen_now - still.position;
        let dof = still.dof as f64;
        let fits = still.chi2 <= dof + 2.0 * (2.0 * dof).sqrt();
        if moved.norm() < KICK_MIN_MOVE_M && fits {
            return None;
        }
        // A kick needs images from before it (a window may be short: the robots'
        // first images, or after a ball faster than `max_speed_mps`): without, the
        // kicked fit is the rolling one.
        let oldest_dt_s = self
            .robots
            .iter()
            .flat_map(|r| r.images.iter().map(ImageMeas::first_dt_s))
            .fold(0.0, f64::min);
        let rolled = |f: &BallFix| {
            f.path
                .kicked_from()
                .is_some_and(|from| (f.position - from).norm() >= KICK_MIN_MOVE_M)
        };
        // A fit that lies still after the kick is a still ball's (found from another
        // start), not a kick.
        let solve_at = |before_s: f64| {
            self.solve_with(
                seen_now,
                moved / before_s,
                Motion::KickedBefore(before_s),
                Some(&still.poses),
            )
            .filter(rolled)
        };
        let mut tried: Vec<(f64, Option<BallFix>)> = KICK_BEFORE_S
            .iter()
            .filter(|&&t| -t >= oldest_dt_s + KICK_MIN_BEFORE_S)
            .map(|&t| (t, solve_at(t)))
            .collect();
        // The kick between the times tried: at the vertex of the parabola through the
        // best one and its neighbours, twice (χ² is a parabola in the kick time only
        // near its minimum).
        for _ in 0..KICK_REFINEMENTS {
            let chi2 = |k: usize| tried[k].1.as_ref().map_or(f64::INFINITY, |f| f.chi2);
            let Some(i) = (0..tried.len()).min_by(|&a, &b| chi2(a).total_cmp(&chi2(b))) else {
                break;
            };
            if i == 0
                || i + 1 >= tried.len()
                || !chi2(i - 1).is_finite()
                || !chi2(i + 1).is_finite()
            {
                break;
            }
            let (t0, t1, t2) = (tried[i - 1].0, tried[i].0, tried[i + 1].0);
            let (c0, c1, c2) = (chi2(i - 1), chi2(i), chi2(i + 1));
            let den = (t1 - t0) * (c1 - c2) - (t1 - t2) * (c1 - c0);
            if den.abs() <= 1e-12 {
                break;
            }
            let t =
                t1 - 0.5 * ((t1 - t0).powi(2) * (c1 - c2) - (t1 - t2).powi(2) * (c1 - c0)) / den;
            if !(t > t0 && t < t2) || (t - t1).abs() < 1e-3 {
                break;
            }
            let at = if t < t1 { i } else { i + 1 };
            tried.insert(at, (t, solve_at(t)));
        }
        tried
            .into_iter()
            .filter_map(|(_, f)| f)
            .min_by(|a, b| a.chi2.total_cmp(&b.chi2))
    }
}
