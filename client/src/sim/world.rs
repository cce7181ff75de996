//! The simulated world: robots with true trajectories and cameras, and the ball.

use crate::frames::{Pose, Vec2, normalize_angle};
use crate::lines::drive::DriveStep;
use crate::noise::ImageNoise;
use crate::proto;
use locus_field::motion::roll;
use locus_field::observation::{AiboCamera, half_width};
use rand::Rng;

/// The head pans sinusoidally: amplitude (rad) and period (s); amplitude 0: fixed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadScan {
    pub amplitude_rad: f64,
    pub period_s: f64,
}

impl HeadScan {
    pub fn pan(&self, t: f64) -> f64 {
        if self.amplitude_rad == 0.0 || self.period_s <= 0.0 {
            return 0.0;
        }
        self.amplitude_rad * (std::f64::consts::TAU * t / self.period_s).sin()
    }
}

/// What a robot's camera reports.
#[derive(Debug, Clone, PartialEq)]
pub enum View {
    /// Whatever is inside the camera's field of view and range and not hidden behind
    /// another robot.
    Camera,
    /// Exactly these landmarks (ids) and the ball, as in the paper's experiments.
    Only {
        flags: Vec<String>,
        goals: Vec<String>,
        ball: bool,
    },
}

/// One simulated robot.
#[derive(Debug, Clone)]
pub struct SimRobot {
    pub id: String,
    /// True pose and reported odometry per frame, at `rate_hz`.
    pub steps: Vec<DriveStep>,
    pub rate_hz: f64,
    /// Capture times are offset by this, so robots do not all see at the same instant.
    pub offset_s: f64,
    pub view: View,
    pub head: HeadScan,
    /// The server pose to start the localizer at (None: globally uncertain).
    pub initial_pose: Option<Pose>,
}

/// Radius of a robot as an obstacle to the view, m.
pub const ROBOT_RADIUS_M: f64 = 0.12;

/// (time s, position, velocity) of a kick.
type Kick = (f64, (f64, f64), (f64, f64));

/// Piecewise rolling ball: kicked at given times with given velocities.
#[derive(Debug, Clone, PartialEq)]
pub struct SimBall {
    /// Each kick in time order; the first is the start.
    kicks: Vec<Kick>,
    pub deceleration_mps2: f64,
}

impl SimBall {
    pub fn still(p: (f64, f64)) -> Self {
        Self {
            kicks: vec![(0.0, p, (0.0, 0.0))],
            deceleration_mps2: 0.4,
        }
    }

    /// Starts at `p` with velocity `v`.
    pub fn rolling(p: (f64, f64), v: (f64, f64), deceleration_mps2: f64) -> Self {
        Self {
            kicks: vec![(0.0, p, v)],
            deceleration_mps2,
        }
    }

    /// Adds a kick at `t` (after the previous ones) with velocity `v`.
    pub fn kick(&mut self, t: f64, v: (f64, f64)) {
        let (p, _) = self.at(t);
        self.kicks.push((t, p, v));
    }

    /// Times of the kicks after the start, s.
    pub fn kick_times(&self) -> Vec<f64> {
        self.kicks.iter().skip(1).map(|k| k.0).collect()
    }

    /// Position and velocity at `t`.
    pub fn at(&self, t: f64) -> ((f64, f64), (f64, f64)) {
        let &(t0, p, v) = self
            .kicks
            .iter()
            .rev()
            .find(|k| k.0 <= t)
            .unwrap_or(&self.kicks[0]);
        // The law of motion the server's ball model predicts with.
        let (x, y, vx, vy) = roll(p.0, p.1, v.0, v.1, t - t0, self.deceleration_mps2);
        ((x, y), (vx, vy))
    }
}

/// Whether something at robot-frame `bearing` and `distance` is hidden by another
/// robot at (`other_bearing`, `other_distance`).
fn hidden_by(bearing: f64, distance: f64, other_bearing: f64, other_distance: f64) -> bool {
    if other_distance >= distance || other_distance <= ROBOT_RADIUS_M {
        return false;
    }
    normalize_angle(bearing - other_bearing).abs() < half_width(ROBOT_RADIUS_M, other_distance)
}

/// The poses of every robot but robot `r`: the robots robot `r` may see, and that
/// may hide what it looks at.
pub fn others(poses: &[Pose], r: usize) -> Vec<Pose> {
    poses
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != r)
        .map(|(_, p)| *p)
        .collect()
}

/// The percepts of one image of a robot at true `pose` with head `pan`, the ball at
/// `ball` (`None`: no ball on the field), the other robots at `others`. The one
/// percept model of the simulator and of the end-to-end tests.
#[allow(clippy::too_many_arguments)]
pub fn percepts(
    map: &proto::FieldMap,
    camera: &AiboCamera,
    view: &View,
    pose: &Pose,
    pan: f64,
    ball: Option<(f64, f64)>,
    others: &[Pose],
    img: &ImageNoise,
    rng: &mut impl Rng,
) -> (
    Option<proto::BallPercept>,
    Vec<proto::FlagPercept>,
    Vec<proto::GoalPercept>,
) {
    let img = &img.at(pan, map.ball_radius);
    let visible = |x: f64, y: f64| {
        let (b, d) = pose.observe(Vec2::new(x, y));
        camera.in_view(b, pan)
            && d <= camera.range_m
            && !others.iter().any(|o| {
                let (ob, od) = pose.observe(Vec2::new(o.x, o.y));
                hidden_by(b, d, ob, od)
            })
    };
    match view {
        View::Only {
            flags,
            goals,
            ball: sees_ball,
        } => (
            ball.filter(|_| *sees_ball)
                .map(|b| img.ball(pose, b.0, b.1, rng)),
            map.landmarks
                .iter()
                .filter(|l| flags.contains(&l.id))
                .filter_map(|l| img.flag(pose, l, rng))
                .collect(),
            map.goals
                .iter()
                .filter(|g| goals.contains(&g.id))
                .filter_map(|g| img.goal(pose, g, rng))
                .collect(),
        ),
        View::Camera => {
            let b = ball
                .filter(|b| {
                    visible(b.0, b.1)
                        && pose.observe(Vec2::new(b.0, b.1)).1 >= camera.min_ball_distance_m
                })
                .map(|b| img.ball(pose, b.0, b.1, rng));
            let flags = map
                .landmarks
                .iter()
                .filter(|l| {
                    let p = l.position.unwrap_or_default();
                    visible(p.x, p.y)
                })
                .filter_map(|l| img.flag(pose, l, rng))
                .collect();
            let goals = map
                .goals
                .iter()
                .filter_map(|g| {
                    let (l, r) = (g.left_post?, g.right_post?);
                    let (sl, sr) = (visible(l.x, l.y), visible(r.x, r.y));
                    if !(sl || sr) {
                        return None;
                    }
                    let mut p = img.goal(pose, g, rng)?;
                    if !sl {
                        p.left_post_bearing = None;
                    }
                    if !sr {
                        p.right_post_bearing = None;
                    }
                    Some(p)
                })
                .collect();
            (b, flags, goals)
        }
    }
}

/// Odometry `b` applied after `a` (both robot-frame increments): what a robot whose
/// frame `a` was dropped reports with its next frame.
pub fn compose(a: proto::Odometry, b: proto::Odometry) -> proto::Odometry {
    let (s, c) = a.dtheta.sin_cos();
    proto::Odometry {
        dx: a.dx + c * b.dx - s * b.dy,
        dy: a.dy + s * b.dx + c * b.dy,
        dtheta: normalize_angle(a.dtheta + b.dtheta),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kicked_ball_rolls_and_stops() {
        let mut b = SimBall::rolling((0.0, 0.0), (1.0, 0.0), 0.4);
        let ((x, _), (vx, _)) = b.at(1.0);
        assert!((x - 0.8).abs() < 1e-12 && (vx - 0.6).abs() < 1e-12);
        b.kick(1.0, (0.0, 0.5));
        let ((x, y), _) = b.at(2.0);
        assert!((x - 0.8).abs() < 1e-12 && (y - 0.3).abs() < 1e-12);
        let ((_, y), v) = b.at(100.0);
        assert!((y - 0.3125).abs() < 1e-12 && v == (0.0, 0.0));
    }

    #[test]
    fn a_robot_in_between_hides_what_is_behind_it() {
        assert!(hidden_by(0.0, 2.0, 0.02, 1.0));
        assert!(!hidden_by(0.0, 2.0, 0.3, 1.0));
        assert!(!hidden_by(0.0, 0.8, 0.0, 1.0));
        let a = proto::Odometry {
            dx: 1.0,
            dy: 0.0,
            dtheta: std::f64::consts::FRAC_PI_2,
        };
        let b = proto::Odometry {
            dx: 1.0,
            dy: 0.0,
            dtheta: 0.0,
        };
        let c = compose(a, b);
        assert!((c.dx - 1.0).abs() < 1e-12 && (c.dy - 1.0).abs() < 1e-12);
    }
}
