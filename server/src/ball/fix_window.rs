//! The images a batch fix takes: each robot's recent percepts, with where the robot
//! stood at each relative to its newest image (the odometry in between composed), a
//! pose prior when its localizer may be trusted, and the pose of the last fix to
//! start the next one from.

use crate::ball::batch_fix::{FixImage, FixRobot};
use crate::frame::Frame;
use locus_field::geometry::{Odometry, Pose2};
use nalgebra::Matrix3;
use std::collections::{BTreeMap, VecDeque};

/// `a ∘ b`: the pose `b` (in `a`'s frame) in `a`'s parent frame — `Pose2::moved`
/// by `b` read as an odometry step.
fn compose(a: &Pose2, b: &Pose2) -> Pose2 {
    a.moved(&Odometry {
        dx: b.x,
        dy: b.y,
        dtheta: b.theta,
    })
}

/// The inverse of an odometry step, as a pose in the new robot frame: the step that
/// takes its end back to its start (`Pose2::odometry_to`).
fn inverse(o: &Odometry) -> Pose2 {
    let back = Pose2::new(o.dx, o.dy, o.dtheta).odometry_to(&Pose2::default());
    Pose2::new(back.dx, back.dy, back.dtheta)
}

#[derive(Default)]
struct RobotImages {
    images: VecDeque<FixImage>,
    prior: Option<(Pose2, Matrix3<f64>)>,
    start: Option<Pose2>,
}

/// Every robot's recent images, by robot id.
#[derive(Default)]
pub(crate) struct FixWindow {
    robots: BTreeMap<String, RobotImages>,
}

impl FixWindow {
    /// Takes robot `robot_id`'s accepted frame: earlier images move back by its
    /// odometry; an image with percepts is kept (at most `max_images`, none more
    /// than `window_us` older than this frame: no fix reaches further back, and a
    /// robot sending at 5 Hz would otherwise carry six seconds of them), and the
    /// prior is the localizer's pose after this frame when it may be trusted.
    pub fn push(
        &mut self,
        robot_id: &str,
        frame: &Frame,
        prior: Option<(Pose2, Matrix3<f64>)>,
        max_images: usize,
        window_us: u64,
    ) {
        // Looked up before it is inserted: no id copied per frame.
        if !self.robots.contains_key(robot_id) {
            self.robots
                .insert(robot_id.to_string(), RobotImages::default());
        }
        let Some(robot) = self.robots.get_mut(robot_id) else {
            return;
        };
        let back = inverse(&frame.odometry);
        for im in &mut robot.images {
            im.offset = compose(&back, &im.offset);
        }
        robot.start = robot.start.map(|p| p.moved(&frame.odometry));
        robot.prior = prior;
        if frame.ball.is_some() || !frame.flags.is_empty() || !frame.goals.is_empty() {
            robot.images.push_back(FixImage {
                capture_us: frame.capture_time_us,
                offset: Pose2::default(),
                ball: frame.ball,
                flags: frame.flags.clone(),
                goals: frame.goals.clone(),
            });
        }
        let oldest = frame.capture_time_us.saturating_sub(window_us);
        while robot.images.len() > max_images
            || robot
                .images
                .front()
                .is_some_and(|im| im.capture_us < oldest)
        {
            robot.images.pop_front();
        }
    }

    /// Forgets a robot (unregistered, or reset: its odometry chain is broken).
    pub fn forget(&mut self, robot_id: &str) {
        self.robots.remove(robot_id);
    }

    /// The robots that saw the ball between `from_us` and `newest_us` (capture
    /// times), at most `max_robots` (those that saw it last), with their images
    /// then, and their ids.
    pub fn robots(
        &self,
        from_us: u64,
        newest_us: u64,
        max_robots: usize,
    ) -> (Vec<String>, Vec<FixRobot>) {
        let from = from_us;
        let mut last_seen: Vec<(u64, &String)> = self
            .robots
            .iter()
            .filter_map(|(id, r)| {
                r.images
                    .iter()
                    .rev()
                    .find(|im| {
                        im.ball.is_some() && im.capture_us >= from && im.capture_us <= newest_us
                    })
                    .map(|im| (im.capture_us, id))
            })
            .collect();
        last_seen.sort_by_key(|(t, _)| std::cmp::Reverse(*t));
        let chosen: std::collections::BTreeSet<&String> = last_seen
            .iter()
            .take(max_robots)
            .map(|(_, id)| *id)
            .collect();
        let mut ids = Vec::new();
        let mut robots = Vec::new();
        for (id, r) in self.robots.iter().filter(|(id, _)| chosen.contains(id)) {
            let images: Vec<FixImage> = r
                .images
                .iter()
                .filter(|im| im.capture_us >= from && im.capture_us <= newest_us)
                .cloned()
                .collect();
            if images.iter().any(|im| im.ball.is_some()) {
                ids.push(id.clone());
                robots.push(FixRobot {
                    images,
                    prior: r.prior,
                    start: r.start,
                });
            }
        }
        (ids, robots)
    }

    /// The poses of a fix, to start the next one from.
    pub fn set_starts(&mut self, ids: &[String], poses: &[Pose2]) {
        for (id, p) in ids.iter().zip(poses) {
            if let Some(r) = self.robots.get_mut(id) {
                r.start = Some(*p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_follow_the_odometry_back() {
        // A robot at the origin walks 1 m forward, turns left by 90°, walks 1 m.
        let start = Pose2::new(0.0, 0.0, 0.0);
        let steps = [
            Odometry {
                dx: 1.0,
                dy: 0.0,
                dtheta: std::f64::consts::FRAC_PI_2,
            },
            Odometry {
                dx: 1.0,
                dy: 0.0,
                dtheta: 0.0,
            },
        ];
        let mut offset = Pose2::default();
        let mut pose = start;
        for s in &steps {
            offset = compose(&inverse(s), &offset);
            pose = pose.moved(s);
        }
        // The first pose, seen from the last, and composed back onto the last.
        let back = compose(&pose, &offset);
        assert!((back.x - start.x).abs() < 1e-12, "{back:?}");
        assert!((back.y - start.y).abs() < 1e-12, "{back:?}");
        assert!(locus_field::geometry::normalize_angle(back.theta - start.theta).abs() < 1e-12);
    }

    #[test]
    fn the_window_keeps_robots_that_saw_the_ball_recently() {
        let ball = Some(crate::frame::BallPercept {
            bearing: 0.1,
            distance: 1.0,
        });
        let frame = |t: u64, ball| Frame {
            capture_time_us: t,
            ball,
            ..Default::default()
        };
        let mut w = FixWindow::default();
        for k in 0..5 {
            w.push("a", &frame(100_000 * k, ball), None, 3, 1_000_000);
        }
        w.push("b", &frame(50_000, ball), None, 3, 1_000_000);
        w.push("c", &frame(400_000, None), None, 3, 1_000_000);
        // At most three images of a; b's image is older than the window; c saw no ball.
        let (ids, robots) = w.robots(150_000, 400_000, 8);
        assert_eq!(ids, ["a"]);
        assert_eq!(
            robots[0]
                .images
                .iter()
                .map(|i| i.capture_us)
                .collect::<Vec<_>>(),
            [200_000, 300_000, 400_000]
        );
        // With room for one robot, the one that saw the ball last.
        w.push("d", &frame(350_000, ball), None, 3, 1_000_000);
        assert_eq!(w.robots(150_000, 400_000, 1).0, ["a"]);
        assert_eq!(w.robots(150_000, 340_000, 1).0, ["a"]);
        assert_eq!(w.robots(150_000, 360_000, 1).0, ["d"]);
        // A frame 1.2 s on drops what lies more than the window (1 s) before it.
        w.push("a", &frame(1_600_000, ball), None, 3, 1_000_000);
        assert_eq!(
            w.robots(0, 1_600_000, 8).1[0]
                .images
                .iter()
                .map(|i| i.capture_us)
                .collect::<Vec<_>>(),
            [1_600_000]
        );
        w.forget("d");
        w.forget("a");
        assert!(w.robots(150_000, 400_000, 8).0.is_empty());
    }
}
