//! Border-line localization (Marando, Piaggio & Scalzo §3.2) for robots on a walled
//! field: each segment a robot extracted gives the distance to a wall and the wall's
//! direction in the robot frame; the odometric heading (good to ±45°) tells which wall
//! it is, and two lines plus a goal sighting, or one line with the goal inside it,
//! tell it without odometry. The correction runs as an EKF whose gains come from the
//! covariances and a distance-dependent measurement noise, or (selectable, to compare)
//! with the paper's fixed distance-dependent gains kl, kh.

use super::motion::{MotionNoise, gaussian_belief, gaussian_estimate, predict_gaussian};
use super::{FrameContext, PoseBelief, SelfLocalizer};
use crate::estimate::PoseEstimate;
use crate::frame::{Frame, GoalSighting, LineSegment};
use locus_field::geometry::{Pose2, Rect, Vec2, normalize_angle};
use locus_field::map::FieldMap;
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Matrix3x2, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_4, PI};

/// How a matched line corrects the pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BorderUpdate {
    /// Extended Kalman filter: gains from the pose covariance and the measurement σ.
    Ekf,
    /// The paper's fixed gains kl (distance) and kh (angle), falling with distance.
    FixedGain,
}

/// Settings of the border-line filter (`[border_kalman]` in the server config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BorderKalmanParams {
    /// σ of a segment's wall distance: `distance_sigma_m + distance_sigma_per_m2·d²`
    /// (perspective inversion loses depth resolution with the square of the distance).
    pub distance_sigma_m: f64,
    pub distance_sigma_per_m2: f64,
    /// σ of a segment's direction: `angle_sigma_rad + angle_sigma_per_m·d`.
    pub angle_sigma_rad: f64,
    pub angle_sigma_per_m: f64,
    /// A line is matched to the wall whose direction is within this of the one the
    /// predicted heading gives (the paper's ±45°).
    pub association_rad: f64,
    /// Fixed-gain update: gains at distance 0, halved at `gain_falloff_m`.
    pub distance_gain: f64,
    pub heading_gain: f64,
    pub gain_falloff_m: f64,
    /// Innovation gate (squared Mahalanobis distance) of one line.
    pub gate_z2: f64,
    /// After this many gated lines in a row the pose covariance grows by the
    /// `recovery_sigma_*`, so a crash the odometry missed is taken in.
    pub gated_before_recovery: u32,
    pub recovery_sigma_xy: f64,
    pub recovery_sigma_theta: f64,
}

impl Default for BorderKalmanParams {
    fn default() -> Self {
        Self {
            distance_sigma_m: 0.02,
            distance_sigma_per_m2: 0.008,
            angle_sigma_rad: 0.01,
            angle_sigma_per_m: 0.004,
            association_rad: FRAC_PI_4,
            distance_gain: 0.3,
            heading_gain: 0.3,
            gain_falloff_m: 2.0,
            gate_z2: 16.0,
            gated_before_recovery: 3,
            recovery_sigma_xy: 0.2,
            recovery_sigma_theta: 0.2,
        }
    }
}

impl BorderKalmanParams {
    pub fn validate(&self) -> Result<(), String> {
        locus_field::params::check_non_negative(
            "border_kalman",
            &[
                ("distance_sigma_per_m2", self.distance_sigma_per_m2),
                ("angle_sigma_per_m", self.angle_sigma_per_m),
                ("recovery_sigma_xy", self.recovery_sigma_xy),
                ("recovery_sigma_theta", self.recovery_sigma_theta),
            ],
        )?;
        locus_field::params::check_positive(
            "border_kalman",
            &[
                ("distance_sigma_m", self.distance_sigma_m),
                ("angle_sigma_rad", self.angle_sigma_rad),
                ("gain_falloff_m", self.gain_falloff_m),
                ("gate_z2", self.gate_z2),
            ],
        )?;
        locus_field::params::check_unit_interval(
            "border_kalman",
            &[
                ("distance_gain", self.distance_gain),
                ("heading_gain", self.heading_gain),
            ],
        )?;
        if !(self.association_rad > 0.0 && self.association_rad <= PI / 2.0) {
            return Err(format!(
                "border_kalman.association_rad: {} must be in (0, π/2]",
                self.association_rad
            ));
        }
        Ok(())
    }
}

/// A straight border of the field: the points p with n·p = offset, n = (cos φ, sin φ)
/// pointing from the field toward the wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallLine {
    pub normal_angle: f64,
    pub offset: f64,
}

impl WallLine {
    fn normal(&self) -> Vec2 {
        Vec2::new(self.normal_angle.cos(), self.normal_angle.sin())
    }

    /// Distance from a point inside the field to the line.
    pub fn distance_from(&self, p: Vec2) -> f64 {
        self.offset - self.normal().dot(&p)
    }
}

/// The distinct wall lines of a map (collinear walls, like the two pieces of an end
/// wall beside its goal, are one line).
pub fn wall_lines(map: &FieldMap) -> Vec<WallLine> {
    let centre = map.carpet.centre();
    let mut out: Vec<WallLine> = Vec::new();
    for w in &map.walls {
        let (a, b) = (w.start_point(), w.end_point());
        let d = b - a;
        let mut n = Vec2::new(d.y, -d.x) / d.norm();
        if n.dot(&(a - centre)) < 0.0 {
            n = -n;
        }
        let line = WallLine {
            normal_angle: n.y.atan2(n.x),
            offset: n.dot(&a),
        };
        let same = out.iter().any(|l| {
            normalize_angle(l.normal_angle - line.normal_angle).abs() < 1e-3
                && (l.offset - line.offset).abs() < 1e-3
        });
        if !same {
            out.push(line);
        }
    }
    out
}

/// A segment as a measurement: distance from the robot to its line, and the bearing
/// of the foot of the perpendicular (the wall's normal in the robot frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineMeasurement {
    pub distance: f64,
    pub normal_bearing: f64,
    /// The segment's ends, robot frame.
    pub start: Vec2,
    pub end: Vec2,
}

impl LineMeasurement {
    /// None for a segment whose line passes (almost) through the robot.
    pub fn from_segment(s: &LineSegment) -> Option<Self> {
        let d = s.end - s.start;
        let len = d.norm();
        if len < 1e-6 {
            return None;
        }
        let u = d / len;
        let foot = s.start - u * s.start.dot(&u);
        let distance = foot.norm();
        (distance > 0.01).then(|| Self {
            distance,
            normal_bearing: foot.y.atan2(foot.x),
            start: s.start,
            end: s.end,
        })
    }

    fn midpoint_bearing(&self) -> f64 {
        let m = 0.5 * (self.start + self.end);
        m.y.atan2(m.x)
    }

    /// Where the ray at `bearing` meets this line, and how far that is outside the
    /// segment (0 inside), m.
    fn ray_hit_outside(&self, bearing: f64) -> Option<f64> {
        let r = Vec2::new(bearing.cos(), bearing.sin());
        let n = Vec2::new(self.normal_bearing.cos(), self.normal_bearing.sin());
        let along_n = r.dot(&n);
        if along_n <= 1e-6 {
            return None;
        }
        let hit = r * (self.distance / along_n);
        let u = (self.end - self.start).normalize();
        let (t, t0, t1) = (hit.dot(&u), self.start.dot(&u), self.end.dot(&u));
        let (lo, hi) = (t0.min(t1), t0.max(t1));
        Some((lo - t).max(t - hi).max(0.0))
    }
}

/// Outside the segment, a goal still counts as "within" a line up to this, m (a goal
/// mouth splits the wall, and the extractor merges the pieces only if both are seen).
const GOAL_WITHIN_MARGIN_M: f64 = 1.0;

/// Pose belief from border lines.
pub struct BorderKalman {
    params: BorderKalmanParams,
    update: BorderUpdate,
    noise: MotionNoise,
    carpet: Rect,
    lines: Vec<WallLine>,
    /// Goal id index → index into `lines` of the wall it sits in.
    goal_lines: Vec<Option<usize>>,
    belief: Option<(Pose2, Matrix3<f64>)>,
    gated_in_a_row: u32,
}

impl BorderKalman {
    pub fn new(
        map: &FieldMap,
        params: BorderKalmanParams,
        update: BorderUpdate,
        noise: MotionNoise,
        initial: Option<PoseBelief>,
    ) -> Self {
        let lines = wall_lines(map);
        let goal_lines = map
            .goals
            .iter()
            .map(|g| {
                let mid = 0.5 * (g.left() + g.right());
                lines.iter().position(|l| l.distance_from(mid).abs() < 0.05)
            })
            .collect();
        let mut s = Self {
            params,
            update,
            noise,
            carpet: map.carpet,
            lines,
            goal_lines,
            belief: None,
            gated_in_a_row: 0,
        };
        s.reset(initial);
        s
    }

    fn sigmas(&self, m: &LineMeasurement) -> (f64, f64) {
        let p = &self.params;
        let d = m.distance;
        (
            p.distance_sigma_m + p.distance_sigma_per_m2 * d * d,
            p.angle_sigma_rad + p.angle_sigma_per_m * d,
        )
    }

    /// The wall whose direction the heading `theta` makes of this line's, within the
    /// association window; among parallel walls the one at the measured distance.
    fn match_by_heading(&self, m: &LineMeasurement, pose: &Pose2) -> Option<usize> {
        let phi = normalize_angle(m.normal_bearing + pose.theta);
        let p = Vec2::new(pose.x, pose.y);
        self.lines
            .iter()
            .enumerate()
            .filter(|(_, l)| {
                normalize_angle(l.normal_angle - phi).abs() <= self.params.association_rad
            })
            .min_by(|(_, a), (_, b)| {
                let da = (a.distance_from(p) - m.distance).abs();
                let db = (b.distance_from(p) - m.distance).abs();
                da.total_cmp(&db)
            })
            .map(|(k, _)| k)
    }

    /// The paper's goal cases: with two lines, the goal's wall is the one whose
    /// segment lies on the goal's side of their corner; with one line, it is that
    /// line if the goal is within it. Returns (measurement index, wall) pairs and the
    /// heading they imply, without using odometry.
    fn match_by_goal(
        &self,
        ms: &[LineMeasurement],
        goal: &GoalSighting,
    ) -> Option<(Vec<(usize, usize)>, f64)> {
        let goal_wall = (*self.goal_lines.get(goal.goal)?)?;
        let end = match ms {
            [m] => {
                let outside = m.ray_hit_outside(goal.bearing)?;
                (outside <= GOAL_WITHIN_MARGIN_M).then_some(0)?
            }
            [a, b] => {
                let corner = intersection(a, b)?;
                let corner_bearing = corner.y.atan2(corner.x);
                let side = |x: f64| normalize_angle(x - corner_bearing).signum();
                let goal_side = side(goal.bearing);
                [a, b]
                    .iter()
                    .position(|m| side(m.midpoint_bearing()) == goal_side)?
            }
            _ => return None,
        };
        let line = &self.lines[goal_wall];
        let theta = normalize_angle(line.normal_angle - ms[end].normal_bearing);
        let mut pairs = vec![(end, goal_wall)];
        if ms.len() == 2 {
            let other = 1 - end;
            let pose = Pose2::new(0.0, 0.0, theta);
            // The side wall: perpendicular to the end wall, by the heading just found.
            let phi = normalize_angle(ms[other].normal_bearing + pose.theta);
            let k = self
                .lines
                .iter()
                .enumerate()
                .filter(|(_, l)| normalize_angle(l.normal_angle - phi).abs() <= FRAC_PI_4)
                .map(|(k, _)| k)
                .next()?;
            pairs.push((other, k));
        }
        Some((pairs, theta))
    }

    /// The pose the goal-matched lines give by themselves (unmatched coordinates from
    /// `prior`), with its covariance.
    fn direct_fix(
        &self,
        ms: &[LineMeasurement],
        pairs: &[(usize, usize)],
        theta: f64,
        prior: Option<&(Pose2, Matrix3<f64>)>,
    ) -> (Pose2, Matrix3<f64>) {
        let (mut p, mut var) = match prior {
            Some((pose, cov)) => (
                Vec2::new(pose.x, pose.y),
                Vector2::new(cov[(0, 0)], cov[(1, 1)]),
            ),
            None => {
                let c = self.carpet.centre();
                (
                    c,
                    Vector2::new(
                        self.carpet.width().powi(2) / 12.0,
                        self.carpet.height().powi(2) / 12.0,
                    ),
                )
            }
        };
        let mut theta_var: f64 = f64::INFINITY;
        for &(mi, k) in pairs {
            let (m, l) = (&ms[mi], &self.lines[k]);
            let (sd, sa) = self.sigmas(m);
            theta_var = theta_var.min(sa * sa);
            // Move p along the wall normal to the measured distance.
            let n = l.normal();
            p += n * (l.distance_from(p) - m.distance);
            // The normal is along x or y on a rectangular field; elsewhere this
            // assigns the variance to the dominant axis.
            if n.x.abs() >= n.y.abs() {
                var.x = sd * sd;
            } else {
                var.y = sd * sd;
            }
        }
        (
            Pose2::new(p.x, p.y, theta),
            Matrix3::from_diagonal(&Vector3::new(var.x, var.y, theta_var)),
        )
    }

    /// One line's correction of the belief; false when gated.
    fn correct(
        &self,
        pose: &mut Pose2,
        cov: &mut Matrix3<f64>,
        m: &LineMeasurement,
        k: usize,
        gate: bool,
    ) -> bool {
        let l = &self.lines[k];
        let n = l.normal();
        let predicted = Vector2::new(
            l.distance_from(Vec2::new(pose.x, pose.y)),
            normalize_angle(l.normal_angle - pose.theta),
        );
        let nu = Vector2::new(
            m.distance - predicted.x,
            normalize_angle(m.normal_bearing - predicted.y),
        );
        let h = Matrix2x3::new(-n.x, -n.y, 0.0, 0.0, 0.0, -1.0);
        let (sd, sa) = self.sigmas(m);
        let r = Matrix2::new(sd * sd, 0.0, 0.0, sa * sa);
        let s = h * *cov * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        if gate && (nu.transpose() * s_inv * nu)[0] > self.params.gate_z2 {
            return false;
        }
        let gain: Matrix3x2<f64> = match self.update {
            BorderUpdate::Ekf => *cov * h.transpose() * s_inv,
            BorderUpdate::FixedGain => {
                let falloff = 1.0 / (1.0 + m.distance / self.params.gain_falloff_m);
                let (kl, kh) = (
                    self.params.distance_gain * falloff,
                    self.params.heading_gain * falloff,
                );
                Matrix3x2::new(-kl * n.x, 0.0, -kl * n.y, 0.0, 0.0, -kh)
            }
        };
        let dx = gain * nu;
        let i_kh = Matrix3::identity() - gain * h;
        // Joseph form: the covariance of this gain, optimal or not.
        let new_cov = i_kh * *cov * i_kh.transpose() + gain * r * gain.transpose();
        if !(dx.iter().all(|v| v.is_finite()) && new_cov.iter().all(|v| v.is_finite())) {
            return false;
        }
        *pose = Pose2::new(
            pose.x + dx.x,
            pose.y + dx.y,
            normalize_angle(pose.theta + dx.z),
        );
        *cov = 0.5 * (new_cov + new_cov.transpose());
        true
    }
}

/// Intersection of the two measured lines (robot frame).
fn intersection(a: &LineMeasurement, b: &LineMeasurement) -> Option<Vec2> {
    // n_i · p = d_i for both lines.
    let m = Matrix2::new(
        a.normal_bearing.cos(),
        a.normal_bearing.sin(),
        b.normal_bearing.cos(),
        b.normal_bearing.sin(),
    );
    let inv = m.try_inverse()?;
    let p = inv * Vector2::new(a.distance, b.distance);
    Some(Vec2::new(p.x, p.y))
}

impl SelfLocalizer for BorderKalman {
    fn apply(&mut self, frame: &Frame, _ctx: &FrameContext<'_>) {
        if let Some((pose, cov)) = self.belief.as_mut() {
            predict_gaussian(pose, cov, &frame.odometry, &self.noise);
        }
        let ms: Vec<LineMeasurement> = frame
            .border_lines
            .iter()
            .filter_map(LineMeasurement::from_segment)
            .collect();
        if ms.is_empty() {
            return;
        }
        // The goal cases need no odometry: they fix the heading by themselves.
        let by_goal = frame
            .goal_sighting
            .as_ref()
            .and_then(|g| self.match_by_goal(&ms, g));
        if let Some((pairs, theta)) = &by_goal {
            let fix = self.direct_fix(&ms, pairs, *theta, self.belief.as_ref());
            let far = match &self.belief {
                None => true,
                Some((pose, cov)) => {
                    let d = Vector3::new(
                        fix.0.x - pose.x,
                        fix.0.y - pose.y,
                        normalize_angle(fix.0.theta - pose.theta),
                    );
                    let s = cov + fix.1;
                    s.try_inverse()
                        .is_none_or(|inv| (d.transpose() * inv * d)[0] > self.params.gate_z2)
                }
            };
            // A belief the fix contradicts (or none at all) restarts from the fix.
            if (far && self.update == BorderUpdate::Ekf) || self.belief.is_none() {
                self.belief = Some(fix);
                self.gated_in_a_row = 0;
                return;
            }
        }
        let Some((mut pose, mut cov)) = self.belief else {
            return;
        };
        let pairs: Vec<(usize, usize)> = match by_goal {
            Some((pairs, _)) => pairs,
            None => ms
                .iter()
                .enumerate()
                .filter_map(|(i, m)| self.match_by_heading(m, &pose).map(|k| (i, k)))
                .collect(),
        };
        for (i, k) in pairs {
            let gate = self.update == BorderUpdate::Ekf;
            if self.correct(&mut pose, &mut cov, &ms[i], k, gate) {
                self.gated_in_a_row = 0;
            } else {
                self.gated_in_a_row += 1;
                if self.gated_in_a_row >= self.params.gated_before_recovery {
                    // Lines keep disagreeing: the robot was moved; let them in.
                    let (sxy, st) = (
                        self.params.recovery_sigma_xy,
                        self.params.recovery_sigma_theta,
                    );
                    cov[(0, 0)] += sxy * sxy;
                    cov[(1, 1)] += sxy * sxy;
                    cov[(2, 2)] += st * st;
                    self.gated_in_a_row = 0;
                }
            }
        }
        self.belief = Some((pose, cov));
    }

    fn estimate(&self) -> PoseEstimate {
        gaussian_estimate(self.belief.as_ref(), &self.carpet)
    }

    fn reset(&mut self, pose: Option<PoseBelief>) {
        self.gated_in_a_row = 0;
        self.belief = pose.as_ref().map(gaussian_belief);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::BallEstimate;
    use locus_field::presets::middle_size_2001;
    use locus_field::sensor_model::SensorModel;
    use std::f64::consts::FRAC_PI_2;

    /// The segment of field line a–b as a robot at `truth` sees it.
    fn seen(truth: &Pose2, a: (f64, f64), b: (f64, f64)) -> LineSegment {
        LineSegment {
            start: truth.to_robot(Vec2::new(a.0, a.1)),
            end: truth.to_robot(Vec2::new(b.0, b.1)),
        }
    }

    fn frame(lines: Vec<LineSegment>, goal: Option<GoalSighting>) -> Frame {
        Frame {
            border_lines: lines,
            goal_sighting: goal,
            ..Default::default()
        }
    }

    fn run(f: &mut BorderKalman, frame: &Frame) {
        let map = middle_size_2001();
        let sm = SensorModel::default();
        let ball = BallEstimate::unavailable();
        f.apply(
            frame,
            &FrameContext {
                map: &map,
                sensor_model: &sm,
                ball: &ball,
            },
        );
    }

    fn start(pose: Pose2, sigma_xy: f64, sigma_theta: f64) -> Option<PoseBelief> {
        PoseBelief::from_sigmas("t", pose, sigma_xy, sigma_theta).ok()
    }

    #[test]
    fn the_walled_field_has_four_wall_lines() {
        let lines = wall_lines(&middle_size_2001());
        assert_eq!(lines.len(), 4);
        for (angle, offset) in [(0.0, 4.5), (FRAC_PI_2, 2.5), (PI, 4.5), (-FRAC_PI_2, 2.5)] {
            assert!(
                lines
                    .iter()
                    .any(|l| normalize_angle(l.normal_angle - angle).abs() < 1e-9
                        && (l.offset - offset).abs() < 1e-9),
                "{angle} {offset}: {lines:?}"
            );
        }
        let m = LineMeasurement::from_segment(&LineSegment {
            start: Vec2::new(2.0, 1.0),
            end: Vec2::new(2.0, -1.0),
        })
        .unwrap();
        assert!((m.distance - 2.0).abs() < 1e-12 && m.normal_bearing.abs() < 1e-12);
    }

    #[test]
    fn two_walls_pull_an_offset_belief_onto_the_truth() {
        let map = middle_size_2001();
        let truth = Pose2::new(3.0, 1.4, 0.6);
        for update in [BorderUpdate::Ekf, BorderUpdate::FixedGain] {
            let mut f = BorderKalman::new(
                &map,
                BorderKalmanParams::default(),
                update,
                MotionNoise::default(),
                start(Pose2::new(3.2, 1.25, 0.5), 0.2, 0.15),
            );
            // The end wall (+x) and the left side wall (+y) in front of the robot.
            let lines = vec![
                seen(&truth, (4.5, 0.8), (4.5, 2.0)),
                seen(&truth, (3.6, 2.5), (4.3, 2.5)),
            ];
            for _ in 0..40 {
                run(&mut f, &frame(lines.clone(), None));
            }
            let e = f.estimate();
            let (dx, dy) = (e.pose.x - truth.x, e.pose.y - truth.y);
            let dt = normalize_angle(e.pose.theta - truth.theta);
            assert!(
                dx.hypot(dy) < 0.01 && dt.abs() < 0.005,
                "{update:?}: {:?}",
                e.pose
            );
            assert!(e.covariance[(0, 0)] < 0.01 && e.covariance[(1, 1)] < 0.01);
        }
    }

    #[test]
    fn two_lines_and_the_goal_fix_the_corner_without_odometry() {
        let map = middle_size_2001();
        let truth = Pose2::new(3.2, -1.5, -0.7);
        // The belief is a quarter turn off: heading matching would pick the wrong walls.
        let mut f = BorderKalman::new(
            &map,
            BorderKalmanParams::default(),
            BorderUpdate::Ekf,
            MotionNoise::default(),
            start(Pose2::new(0.0, 0.0, 0.9), 0.1, 0.05),
        );
        // Right side wall (−y) and the end wall beside the blue goal, which is left of
        // the corner.
        let lines = vec![
            seen(&truth, (3.8, -2.5), (4.4, -2.5)),
            seen(&truth, (4.5, -2.4), (4.5, -1.2)),
        ];
        let goal_centre = truth.to_robot(Vec2::new(4.5, 0.0));
        let goal = GoalSighting {
            goal: 0,
            bearing: goal_centre.y.atan2(goal_centre.x),
        };
        run(&mut f, &frame(lines, Some(goal)));
        let e = f.estimate();
        assert!((e.pose.x - truth.x).abs() < 1e-6 && (e.pose.y - truth.y).abs() < 1e-6);
        assert!(normalize_angle(e.pose.theta - truth.theta).abs() < 1e-6);

        // Without a belief at all, one line with the goal inside it fixes x and θ.
        let mut f = BorderKalman::new(
            &map,
            BorderKalmanParams::default(),
            BorderUpdate::Ekf,
            MotionNoise::default(),
            None,
        );
        let truth = Pose2::new(2.0, 0.3, 0.1);
        let line = seen(&truth, (4.5, 1.6), (4.5, -1.6));
        let g = truth.to_robot(Vec2::new(4.5, 0.0));
        run(
            &mut f,
            &frame(
                vec![line],
                Some(GoalSighting {
                    goal: 0,
                    bearing: g.y.atan2(g.x),
                }),
            ),
        );
        let e = f.estimate();
        assert!((e.pose.x - truth.x).abs() < 1e-6, "{:?}", e.pose);
        assert!(normalize_angle(e.pose.theta - truth.theta).abs() < 1e-6);
        assert!(e.covariance[(1, 1)] > 1.0, "y is not observed");
    }

    #[test]
    fn a_crash_the_odometry_missed_is_taken_in() {
        let map = middle_size_2001();
        let mut f = BorderKalman::new(
            &map,
            BorderKalmanParams::default(),
            BorderUpdate::Ekf,
            MotionNoise::default(),
            start(Pose2::new(3.0, 1.4, 0.6), 0.01, 0.01),
        );
        // The robot is really 30 cm and 20° away from where it thinks.
        let truth = Pose2::new(3.25, 1.25, 0.6 + 20f64.to_radians());
        let lines = vec![
            seen(&truth, (4.5, 0.8), (4.5, 2.0)),
            seen(&truth, (3.6, 2.5), (4.3, 2.5)),
        ];
        for _ in 0..30 {
            run(&mut f, &frame(lines.clone(), None));
        }
        let e = f.estimate();
        assert!(
            (e.pose.x - truth.x).hypot(e.pose.y - truth.y) < 0.02,
            "{:?}",
            e.pose
        );
        assert!(normalize_angle(e.pose.theta - truth.theta).abs() < 0.01);
    }
}
