//! The images a batch fix takes: each robot's recent percepts, with where the robot
//! stood at each relative to its newest image (the odometry in between composed), a
//! pose prior when its localizer may be trusted, and the pose of the last fix to
//! start the next one from.
//!
//! The prior is what the localizer knew *before* the window's first image, carried
//! to the newest pose along the odometry: its pose after an image already holds that
//! image's landmarks, and the fix counts them again from their rows (a localized
//! robot's fix twice as sure of its landmark as the data allow).

use crate::ball::batch_fix::{FixImage, FixRobot};
use crate::frame::Frame;
use crate::localizer::motion::moved_by_pose;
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

/// A pose and its covariance (x, y, θ).
pub(crate) type PosePrior = (Pose2, Matrix3<f64>);

/// A kept image and the localizer's pose before it (when trusted), in the world.
struct WindowImage {
    image: FixImage,
    prior_before: Option<PosePrior>,
}

#[derive(Default)]
struct RobotImages {
    images: VecDeque<WindowImage>,
    start: Option<Pose2>,
}

/// `prior` on a pose carried to the pose `step` further on (in the pose's frame),
/// the step taken as exact (the fix takes the odometry between images as exact):
/// mean `p ∘ step`, covariance `J Σ Jᵀ`.
fn carried(prior: &PosePrior, step: &Pose2) -> PosePrior {
    let (p, cov) = prior;
    let mean = compose(p, step);
    let j = moved_by_pose(p.theta.sin_cos(), step.x, step.y);
    (mean, j * cov * j.transpose())
}

/// The inverse of a pose: the pose of the parent frame's origin in its frame.
fn inverse_pose(p: &Pose2) -> Pose2 {
    inverse(&Odometry {
        dx: p.x,
        dy: p.y,
        dtheta: p.theta,
    })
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
    /// robot sending at 5 Hz would otherwise carry six seconds of them), with
    /// `prior_before`: the localizer's pose before it took this frame's percepts
    /// (moved by its odometry), when it may be trusted; `lost`: the localizer lost
    /// its pose (recovering from a reset, poor or too wide), and no prior from
    /// before is kept, this frame's either.
    pub fn push(
        &mut self,
        robot_id: &str,
        frame: &Frame,
        prior_before: Option<PosePrior>,
        lost: bool,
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
            im.image.offset = compose(&back, &im.image.offset);
        }
        robot.start = robot.start.map(|p| p.moved(&frame.odometry));
        let prior_before = if lost {
            // Its localizer lost its pose (carried, kidnapped): a pose believed
            // before no longer chains to where it stands.
            for im in &mut robot.images {
                im.prior_before = None;
            }
            None
        } else {
            prior_before
        };
        if frame.ball.is_some() || !frame.flags.is_empty() || !frame.goals.is_empty() {
            robot.images.push_back(WindowImage {
                image: FixImage {
                    capture_us: frame.capture_time_us,
                    offset: Pose2::default(),
                    ball: frame.ball,
                    flags: frame.flags.clone(),
                    goals: frame.goals.clone(),
                },
                prior_before,
            });
        }
        let oldest = frame.capture_time_us.saturating_sub(window_us);
        while robot.images.len() > max_images
            || robot
                .images
                .front()
                .is_some_and(|im| im.image.capture_us < oldest)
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
    /// then, and their ids. A robot's prior is its localizer's pose before the first
    /// of those images that had one, carried to its newest image (when an earlier
    /// image had none, that prior holds those earlier images already: a lesser
    /// double count than the pose after the newest).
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
                    .map(|im| &im.image)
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
            let within = || {
                r.images
                    .iter()
                    .filter(|im| im.image.capture_us >= from && im.image.capture_us <= newest_us)
            };
            let images: Vec<FixImage> = within().map(|im| im.image.clone()).collect();
            if images.iter().any(|im| im.ball.is_some()) {
                // The image's offset is where it was taken seen from the newest one:
                // the newest pose is that pose moved by the offset's inverse.
                let prior = within().find_map(|im| {
                    im.prior_before
                        .as_ref()
                        .map(|p| carried(p, &inverse_pose(&im.image.offset)))
                });
                ids.push(id.clone());
                robots.push(FixRobot {
                    images,
                    prior,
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
            width_derived: false,
        });
        let frame = |t: u64, ball| Frame {
            capture_time_us: t,
            ball,
            ..Default::default()
        };
        let mut w = FixWindow::default();
        for k in 0..5 {
            w.push("a", &frame(100_000 * k, ball), None, false, 3, 1_000_000);
        }
        w.push("b", &frame(50_000, ball), None, false, 3, 1_000_000);
        w.push("c", &frame(400_000, None), None, false, 3, 1_000_000);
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
        w.push("d", &frame(350_000, ball), None, false, 3, 1_000_000);
        assert_eq!(w.robots(150_000, 400_000, 1).0, ["a"]);
        assert_eq!(w.robots(150_000, 340_000, 1).0, ["a"]);
        assert_eq!(w.robots(150_000, 360_000, 1).0, ["d"]);
        // A frame 1.2 s on drops what lies more than the window (1 s) before it.
        w.push("a", &frame(1_600_000, ball), None, false, 3, 1_000_000);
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

    #[test]
    fn the_prior_is_the_pose_before_the_window_carried_to_the_newest_image() {
        // A robot believed at the origin (σθ = 0.1 rad, x and y exact) before its
        // first image walks 1 m forward, turns left by 90°, walks 1 m: it stands at
        // (1, 1) facing +y, and a heading error at the start moves it sideways by
        // 1 m per rad over the first metre (y) and the second (x, backwards).
        let ball = Some(crate::frame::BallPercept {
            bearing: 0.0,
            distance: 1.0,
            width_derived: false,
        });
        let frame = |t: u64, dx: f64, dtheta: f64| Frame {
            capture_time_us: t,
            ball,
            odometry: Odometry {
                dx,
                dy: 0.0,
                dtheta,
            },
            ..Default::default()
        };
        let before = (
            Pose2::default(),
            Matrix3::from_diagonal(&nalgebra::Vector3::new(0.0, 0.0, 0.01)),
        );
        let mut w = FixWindow::default();
        w.push("a", &frame(0, 0.0, 0.0), Some(before), false, 10, 1_000_000);
        // Later priors (which already hold the first image) are not the window's.
        let later = Some((Pose2::new(5.0, 5.0, 0.0), Matrix3::identity()));
        w.push(
            "a",
            &frame(100_000, 1.0, std::f64::consts::FRAC_PI_2),
            later,
            false,
            10,
            1_000_000,
        );
        w.push("a", &frame(200_000, 1.0, 0.0), later, false, 10, 1_000_000);
        let (_, robots) = w.robots(0, 200_000, 8);
        let (mean, cov) = robots[0].prior.expect("a prior");
        assert!(
            (mean.x - 1.0).abs() < 1e-9 && (mean.y - 1.0).abs() < 1e-9,
            "{mean:?}"
        );
        assert!(
            (mean.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "{mean:?}"
        );
        // x moves by −1 m per rad (the second metre), y by +1 (the first).
        let expected = [
            [0.01, -0.01, -0.01],
            [-0.01, 0.01, 0.01],
            [-0.01, 0.01, 0.01],
        ];
        for (i, row) in expected.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!((cov[(i, j)] - v).abs() < 1e-9, "{cov}");
            }
        }
        // Once the first image left the window, the prior is the one before the next.
        let (_, robots) = w.robots(50_000, 200_000, 8);
        assert_eq!(robots[0].prior.map(|p| p.0.x), Some(6.0));
        // A localizer that reset (the robot carried) drops the priors of before.
        w.push("a", &frame(300_000, 0.0, 0.0), None, true, 10, 1_000_000);
        let (_, robots) = w.robots(0, 300_000, 8);
        assert_eq!(robots[0].prior, None);
    }
}
