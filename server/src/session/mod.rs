//! A field session: one field's map, its robots with their localizers, and the shared
//! ball. A session is updated serially (one frame at a time, behind the lock in
//! `registry::FieldHandle`); different fields are independent.
//!
//! `apply_frame` is the story of one frame: validate it against the robot's order and
//! the map, move and correct the robot's localizer, fuse the ball, answer.
//! `apply_frames` tells it for frames that waited together: each robot's localizer
//! takes its own frames, and the ball fuses them all in one pass.

pub(crate) mod compute;
pub(crate) mod queue;
pub(crate) mod registry;
pub(crate) mod robot;
pub(crate) mod settings;

use crate::ball::fusion::{BallFusionMode, OwnBall, SharedBall, frame_relations, own_pose_trusted};
use crate::ball::merge::field_points;
use crate::ball::relations::Relation;
use crate::error::LocusError;
use crate::estimate::{BallEstimate, PoseEstimate};
use crate::frame::validation::{Continuity, FrameOrder, validate_frame};
use crate::frame::{Frame, FrameInput};
use crate::localizer::{FrameContext, LocalizerKind, PoseBelief, RobotSetup, make_localizer};
use locus_field::geometry::Vec2;
use locus_field::ids::check_id;
use locus_field::map::FieldMap;
use robot::{FrameHistory, RobotSession, RobotSnapshot, validate_pose};
use settings::{SessionSettings, seed_for};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;
use tracing::debug;

/// The answer to one frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FrameOutcome {
    pub sequence: u64,
    pub pose: PoseEstimate,
    pub ball: BallEstimate,
    pub teammates: Vec<(String, PoseEstimate)>,
}

/// Everything known about the field at one moment.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct WorldSnapshot {
    pub robots: Vec<RobotSnapshot>,
    pub ball: BallEstimate,
    pub ball_particles: Vec<(Vec2, f64)>,
}

/// A frame its robot's localizer has taken, waiting for the ball fusion.
struct Localized {
    frame: Frame,
    /// The robot's pose right after this frame.
    pose: PoseEstimate,
    /// What the frame says about the ball (PERCEPT_RELATIONS fields).
    relations: Vec<Relation>,
}

pub(crate) struct FieldSession {
    map: Arc<FieldMap>,
    settings: SessionSettings,
    robots: BTreeMap<String, RobotSession>,
    ball: SharedBall,
}

/// A well-formed robot id, or INVALID_ARGUMENT naming `robot_id`.
fn check_robot_id(robot_id: &str) -> Result<(), LocusError> {
    Ok(check_id("robot_id", robot_id)?)
}

fn robot_not_found(robot_id: &str) -> LocusError {
    LocusError::NotFound(format!(
        "robot_id: robot '{robot_id}' is not registered on this field"
    ))
}

/// The `filter` label of a localizer's update time.
fn filter_name(kind: LocalizerKind) -> &'static str {
    match kind {
        LocalizerKind::Mcl => "mcl",
        LocalizerKind::BorderKalman | LocalizerKind::BorderFixedGain => "border",
    }
}

impl FieldSession {
    pub fn new(map: Arc<FieldMap>, fusion: BallFusionMode, settings: SessionSettings) -> Self {
        let ball = SharedBall::new(fusion, settings.ball_model, map.carpet, settings.seed);
        Self {
            map,
            settings,
            robots: BTreeMap::new(),
            ball,
        }
    }

    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    /// The registered robot `robot_id`: INVALID_ARGUMENT for a malformed id,
    /// NOT_FOUND for an unknown one.
    fn robot_mut(&mut self, robot_id: &str) -> Result<&mut RobotSession, LocusError> {
        check_robot_id(robot_id)?;
        self.robots
            .get_mut(robot_id)
            .ok_or_else(|| robot_not_found(robot_id))
    }

    pub fn register(
        &mut self,
        robot_id: &str,
        team: &str,
        setup: RobotSetup,
    ) -> Result<RobotSnapshot, LocusError> {
        check_robot_id(robot_id)?;
        if !team.is_empty() {
            check_id("team", team)?;
        }
        if let Some(p) = &setup.initial {
            validate_pose("initial_pose", p, &self.map)?;
        }
        if setup.kind.needs_walls() && self.map.walls.is_empty() {
            return Err(LocusError::FailedPrecondition(format!(
                "localizer: {:?} localizes against border walls, and this field has none",
                setup.kind
            )));
        }
        if self.robots.contains_key(robot_id) {
            return Err(LocusError::AlreadyExists(format!(
                "robot_id: robot '{robot_id}' is already registered on this field"
            )));
        }
        if self.robots.len() >= self.settings.max_robots {
            return Err(LocusError::ResourceExhausted(format!(
                "field already has {} robots, the limit",
                self.settings.max_robots
            )));
        }
        let localizer = make_localizer(
            setup,
            &self.settings.localizers,
            &self.map,
            seed_for(self.settings.seed, robot_id),
        );
        let robot = RobotSession::new(team, setup, localizer);
        let snap = robot.snapshot(robot_id, 0);
        self.robots.insert(robot_id.to_string(), robot);
        Ok(snap)
    }

    /// Registers a robot from the store: as `register`, then its frame counters and
    /// order continue where they were saved.
    pub fn restore_robot(
        &mut self,
        robot_id: &str,
        team: &str,
        setup: RobotSetup,
        history: FrameHistory,
    ) -> Result<(), LocusError> {
        self.register(robot_id, team, setup)?;
        let robot = self.robot_mut(robot_id)?;
        robot.frames = history.frames;
        robot.last_sequence = history.last_sequence;
        robot.last_capture_time_us = history.last_capture_time_us;
        robot.order = history.order;
        Ok(())
    }

    /// The shared ball restarts around a saved estimate.
    pub fn restore_ball(&mut self, estimate: BallEstimate) {
        self.ball.restart_around(estimate);
    }

    /// The robots in id order, for snapshots.
    pub fn robots(&self) -> impl Iterator<Item = (&str, &RobotSession)> {
        self.robots.iter().map(|(id, r)| (id.as_str(), r))
    }

    /// The shared ball's current estimate.
    pub fn ball(&self) -> &BallEstimate {
        self.ball.estimate()
    }

    pub fn reset(
        &mut self,
        robot_id: &str,
        pose: Option<PoseBelief>,
    ) -> Result<RobotSnapshot, LocusError> {
        check_robot_id(robot_id)?;
        if let Some(p) = &pose {
            validate_pose("pose", p, &self.map)?;
        }
        self.robot_mut(robot_id)?.localizer.reset(pose);
        self.ball.forget_robot(robot_id);
        let robot = self.robot_mut(robot_id)?;
        // The robot may restart its sequence and clock after a reset.
        robot.order = FrameOrder::default();
        Ok(robot.snapshot(robot_id, 0))
    }

    pub fn unregister(&mut self, robot_id: &str) -> Result<(), LocusError> {
        check_robot_id(robot_id)?;
        self.ball.forget_robot(robot_id);
        self.robots
            .remove(robot_id)
            .map(|_| ())
            .ok_or_else(|| robot_not_found(robot_id))
    }

    /// Validates and applies one frame. A rejected frame changes nothing. (The server
    /// applies frames through `apply_frames`; tests tell single frames.)
    #[cfg(test)]
    pub fn apply_frame(
        &mut self,
        robot_id: &str,
        input: &FrameInput,
        receive_time_us: u64,
    ) -> Result<FrameOutcome, LocusError> {
        let mut outcomes = self.apply_frames(&[(robot_id, input, receive_time_us)]);
        outcomes
            .pop()
            .unwrap_or_else(|| Err(robot_not_found(robot_id)))
    }

    /// Validates and applies the frames `(robot_id, frame, receive_time_us)` that waited
    /// together, in order; one outcome per frame. Each robot's localizer takes its own
    /// frames one by one; the shared ball then fuses every accepted frame in one pass,
    /// and each frame is answered with the ball after that pass. A rejected frame
    /// changes nothing.
    pub fn apply_frames(
        &mut self,
        frames: &[(&str, &FrameInput, u64)],
    ) -> Vec<Result<FrameOutcome, LocusError>> {
        let localized: Vec<Result<Localized, LocusError>> = frames
            .iter()
            .map(|(robot_id, input, receive)| self.localize(robot_id, input, *receive))
            .collect();
        self.fuse_ball(localized.iter().filter_map(|l| l.as_ref().ok()));
        localized
            .into_iter()
            .zip(frames)
            .map(|(l, (robot_id, _, _))| l.map(|l| self.answer(robot_id, l)))
            .collect()
    }

    /// Steps 1 and 2 of a frame: checked against the robot's order and the map, then
    /// the robot's localizer moves by the odometry and takes the percepts.
    fn localize(
        &mut self,
        robot_id: &str,
        input: &FrameInput,
        receive_time_us: u64,
    ) -> Result<Localized, LocusError> {
        check_robot_id(robot_id)?;
        let map = &self.map;
        let robot = self
            .robots
            .get_mut(robot_id)
            .ok_or_else(|| robot_not_found(robot_id))?;
        // 1. The frame is checked against the robot's order and the map.
        let (frame, continuity) = match validate_frame(
            input,
            robot.order,
            map,
            self.settings.max_percepts_per_frame,
            receive_time_us,
        ) {
            Ok(v) => v,
            Err(e) => {
                robot.order.note_refusal(input, &e);
                return Err(e.into());
            }
        };
        if continuity != Continuity::InOrder {
            // Its clock or odometry broke: earlier images no longer chain to this one.
            self.ball.forget_robot(robot_id);
            debug!(
                robot_id,
                ?continuity,
                sequence = frame.sequence,
                "frame ordering restarts"
            );
        }

        // 2. The robot's localizer moves by the odometry and takes the percepts.
        let sm = &self.settings.sensor_model;
        let ctx = FrameContext {
            map,
            sensor_model: sm,
            ball: self.ball.estimate(),
        };
        // What the localizer knew before this frame's percepts: the batch fix's
        // prior for a window starting here (its pose after them already holds
        // them, and the fix counts them from their own rows).
        let keeps_images = self.ball.keeps_images(&self.settings.ball_fix);
        let prior_before = keeps_images
            .then(|| {
                let before = robot.localizer.estimate();
                let before_own = OwnBall {
                    recovering: robot.localizer.recovering(),
                    leaned_on_ball: robot.localizer.leans_on_modeled_ball(),
                };
                own_pose_trusted(&self.settings.ball_model, &frame, &before, before_own)
                    .then(|| (before.pose.moved(&frame.odometry), before.covariance))
            })
            .flatten();
        let started = Instant::now();
        robot.localizer.apply(&frame, &ctx);
        crate::metrics::filter_update(filter_name(robot.kind), started.elapsed());
        robot.accepted(frame.sequence, frame.capture_time_us, input.boot_id);
        robot.last_border_lines.clone_from(&frame.border_lines);
        robot.ego_ball.predict(&frame.odometry);
        if let Some(b) = &frame.ball {
            robot.ego_ball.update(b, sm);
        }
        let pose = robot.localizer.estimate();
        // A pose that leaned on the modeled ball must not send the robot's own ball
        // percept back into the ball model without landmarks of its own.
        let own_ball = OwnBall {
            recovering: robot.localizer.recovering(),
            leaned_on_ball: robot.localizer.leans_on_modeled_ball(),
        };
        // Its pose lost (not only leaning on the ball): a prior believed before may
        // no longer chain to where it stands (carried, kidnapped).
        if keeps_images {
            let lost = !own_pose_trusted(
                &self.settings.ball_model,
                &frame,
                &pose,
                OwnBall {
                    leaned_on_ball: false,
                    ..own_ball
                },
            );
            self.ball.observe_image(
                robot_id,
                &frame,
                prior_before,
                lost,
                &self.settings.ball_fix,
            );
        }
        let relations = match self.ball.mode() {
            BallFusionMode::PerceptRelations => {
                frame_relations(map, sm, &self.settings.ball_model, &frame, &pose, own_ball)
            }
            BallFusionMode::BeliefMerge => Vec::new(),
        };
        Ok(Localized {
            frame,
            pose,
            relations,
        })
    }

    /// Step 3: the shared ball takes what the frames say about it, in one pass.
    fn fuse_ball<'a>(&mut self, frames: impl Iterator<Item = &'a Localized>) {
        let started = Instant::now();
        match self.ball.mode() {
            BallFusionMode::PerceptRelations => {
                let batch: Vec<(&[Relation], &Frame)> =
                    frames.map(|l| (l.relations.as_slice(), &l.frame)).collect();
                if batch.is_empty() {
                    return;
                }
                self.ball.apply_relations_batch(&batch);
                self.ball.refine(
                    &self.map,
                    &self.settings.sensor_model,
                    &self.settings.ball_fix,
                );
            }
            BallFusionMode::BeliefMerge => {
                // The merge reads every robot's current ball, so once after the last
                // frame that saw the ball is the same as once per such frame.
                let Some(receive_time_us) = frames
                    .filter(|l| l.frame.ball.is_some())
                    .map(|l| l.frame.receive_time_us)
                    .last()
                else {
                    return;
                };
                let samples = self.settings.ball_model.particles;
                let per_robot: Vec<Vec<(Vec2, f64)>> = self
                    .robots
                    .values()
                    .filter(|r| r.ego_ball.seen)
                    .map(|r| field_points(&r.ego_ball, &r.localizer.sample_particles(samples)))
                    .collect();
                self.ball.apply_merged(&per_robot, receive_time_us);
            }
        }
        crate::metrics::filter_update("ball", started.elapsed());
    }

    /// Step 4: the answer to a frame, with the robot's pose after it, the shared ball
    /// and its teammates.
    fn answer(&self, robot_id: &str, localized: Localized) -> FrameOutcome {
        let team = self.robots.get(robot_id).map_or("", |r| r.team.as_str());
        let teammates = self
            .robots
            .iter()
            .filter(|(id, r)| id.as_str() != robot_id && !team.is_empty() && r.team == team)
            .map(|(id, r)| (id.clone(), r.localizer.estimate()))
            .collect();
        FrameOutcome {
            sequence: localized.frame.sequence,
            pose: localized.pose,
            ball: self.ball.estimate().clone(),
            teammates,
        }
    }

    /// All robots (in id order) and the ball, with up to `particles` particles each.
    pub fn world(&self, particles: usize) -> WorldSnapshot {
        WorldSnapshot {
            robots: self
                .robots
                .iter()
                .map(|(id, r)| r.snapshot(id, particles))
                .collect(),
            ball: self.ball.estimate().clone(),
            ball_particles: self.ball.sample(particles),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ServerConfig;
    use crate::estimate::Quality;
    use crate::localizer::LocalizerKind;
    use locus_field::geometry::{Odometry, Pose2};
    use locus_field::presets::four_legged_2005;

    fn session() -> FieldSession {
        FieldSession::new(
            Arc::new(four_legged_2005()),
            BallFusionMode::PerceptRelations,
            SessionSettings {
                seed: 1,
                max_robots: 2,
                max_percepts_per_frame: 8,
                ..SessionSettings::for_field(&ServerConfig::default(), "test")
            },
        )
    }

    fn start() -> Option<PoseBelief> {
        PoseBelief::from_sigmas("t", Pose2::new(0.0, 0.0, 0.0), 0.05, 0.05).ok()
    }

    #[test]
    fn a_ball_the_images_leave_free_is_not_reported_tight() {
        // One robot that does not know where it stands sees the ball and one beacon for
        // a second: every place on a curve fits those images, so the ball's reported σ
        // along its widest direction must be tens of cm, not a few.
        let map = four_legged_2005();
        let mut s = session();
        s.register("a", "", RobotSetup::new(LocalizerKind::Mcl, None))
            .unwrap();
        let pose = Pose2::new(-0.5, 0.4, -0.3);
        let ball = Vec2::new(0.6, 0.1);
        let (bearing, distance) = pose.observe(ball);
        let view = locus_field::observation::flag_view(&pose, &map.landmarks[0]).unwrap();
        for k in 0..30u64 {
            let frame = FrameInput {
                sequence: k + 1,
                capture_time_us: k * 33_333,
                ball: Some(crate::frame::BallPercept {
                    bearing,
                    distance,
                    width_derived: false,
                }),
                flags: vec![crate::frame::FlagPerceptInput {
                    landmark_id: map.landmarks[0].id.clone(),
                    left_bearing: view.left_bearing,
                    right_bearing: view.right_bearing,
                    distance: None,
                }],
                ..Default::default()
            };
            s.apply_frame("a", &frame, k * 33_333).unwrap();
        }
        let ball_estimate = s.ball();
        let widest = ball_estimate
            .covariance
            .symmetric_eigenvalues()
            .max()
            .sqrt();
        assert!(widest > 0.2, "{ball_estimate:?}");
    }

    #[test]
    fn two_loci_that_cross_twice_leave_two_modes_of_like_weight() {
        // Two robots that do not know where they stand, each seeing the ball and a
        // beacon on x = −1.35: the ball lies on a circle about each beacon, and the
        // circles cross at the ball and at its mirror image across that line. Both
        // must be reported, neither as the ball.
        let map = four_legged_2005();
        let mut s = session();
        let ball = Vec2::new(-0.6, 0.3);
        let mirror = Vec2::new(-2.1, 0.3);
        let robots = [
            ("a", Pose2::new(-0.2, -0.6, 0.0), 1),
            ("b", Pose2::new(-0.3, 1.2, 0.0), 3),
        ];
        for (id, _, _) in &robots {
            s.register(id, "", RobotSetup::new(LocalizerKind::Mcl, None))
                .unwrap();
        }
        for k in 0..30u64 {
            for (r, (id, pose, flag)) in robots.iter().enumerate() {
                let d = ball - pose.position();
                let pose = Pose2::new(pose.x, pose.y, d.y.atan2(d.x));
                let (bearing, distance) = pose.observe(ball);
                let view =
                    locus_field::observation::flag_view(&pose, &map.landmarks[*flag]).unwrap();
                let t = k * 33_333 + r as u64 * 1_000;
                let frame = FrameInput {
                    sequence: k + 1,
                    capture_time_us: t,
                    ball: Some(crate::frame::BallPercept {
                        bearing,
                        distance,
                        width_derived: false,
                    }),
                    flags: vec![crate::frame::FlagPerceptInput {
                        landmark_id: map.landmarks[*flag].id.clone(),
                        left_bearing: view.left_bearing,
                        right_bearing: view.right_bearing,
                        distance: None,
                    }],
                    ..Default::default()
                };
                s.apply_frame(id, &frame, t).unwrap();
            }
        }
        let estimate = s.ball();
        let weight_at = |p: Vec2| {
            estimate
                .modes
                .iter()
                .filter(|m| (m.position - p).norm() < 0.1)
                .map(|m| m.weight)
                .sum::<f64>()
        };
        let (w_ball, w_mirror) = (weight_at(ball), weight_at(mirror));
        assert!(
            w_ball > 0.2 && w_mirror > 0.2,
            "{w_ball} {w_mirror}: {estimate:?}"
        );
    }

    #[test]
    fn frames_move_the_robot_and_list_teammates() {
        let mut s = session();
        s.register("a", "blue", RobotSetup::new(LocalizerKind::Mcl, start()))
            .unwrap();
        s.register("b", "blue", RobotSetup::new(LocalizerKind::Mcl, None))
            .unwrap();
        let frame = FrameInput {
            sequence: 1,
            odometry: Odometry {
                dx: 0.2,
                dy: 0.0,
                dtheta: 0.0,
            },
            ..Default::default()
        };
        let out = s.apply_frame("a", &frame, 0).unwrap();
        assert!((out.pose.pose.x - 0.2).abs() < 0.03, "{:?}", out.pose);
        assert_eq!(out.teammates.len(), 1);
        assert_eq!(out.teammates[0].0, "b");
        assert_eq!(out.teammates[0].1.quality, Quality::Unknown);
    }

    #[test]
    fn the_world_keeps_the_border_lines_of_each_robots_last_frame() {
        let mut s = session();
        s.register("a", "", RobotSetup::new(LocalizerKind::Mcl, start()))
            .unwrap();
        let line = crate::frame::LineSegment {
            start: Vec2::new(0.5, -0.2),
            end: Vec2::new(0.8, 0.4),
        };
        let mut frame = FrameInput {
            sequence: 1,
            border_lines: vec![line],
            ..Default::default()
        };
        s.apply_frame("a", &frame, 0).unwrap();
        assert_eq!(s.world(0).robots[0].last_border_lines, [line]);
        // A refused frame leaves them; an accepted one without lines clears them.
        frame.border_lines[0].end.x = f64::NAN;
        assert!(s.apply_frame("a", &frame, 0).is_err());
        assert_eq!(s.world(0).robots[0].last_border_lines, [line]);
        frame.sequence = 2;
        frame.border_lines.clear();
        s.apply_frame("a", &frame, 0).unwrap();
        assert!(s.world(0).robots[0].last_border_lines.is_empty());
    }

    #[test]
    fn rejected_frames_and_requests_change_nothing() {
        let mut s = session();
        s.register("a", "", RobotSetup::new(LocalizerKind::Mcl, start()))
            .unwrap();
        let good = FrameInput {
            sequence: 5,
            capture_time_us: 100,
            ..Default::default()
        };
        s.apply_frame("a", &good, 0).unwrap();
        let before = s.world(0);
        let mut bad = good.clone();
        bad.sequence = 6;
        bad.odometry.dx = f64::NAN;
        assert!(matches!(
            s.apply_frame("a", &bad, 0),
            Err(LocusError::Frame(_))
        ));
        let stale = FrameInput {
            sequence: 5,
            ..good.clone()
        };
        assert!(matches!(
            s.apply_frame("a", &stale, 0),
            Err(LocusError::Frame(ref e)) if e.field() == "sequence"
        ));
        assert_eq!(s.world(0), before);

        assert!(matches!(
            s.register("a", "", RobotSetup::new(LocalizerKind::Mcl, None)),
            Err(LocusError::AlreadyExists(_))
        ));
        s.register("b", "", RobotSetup::new(LocalizerKind::Mcl, None))
            .unwrap();
        assert!(matches!(
            s.register("c", "", RobotSetup::new(LocalizerKind::Mcl, None)),
            Err(LocusError::ResourceExhausted(_))
        ));
        assert!(matches!(
            s.apply_frame("zz", &good, 0),
            Err(LocusError::NotFound(_))
        ));
        let mut p = start().unwrap();
        p.covariance[(0, 0)] = f64::NAN;
        assert!(matches!(
            s.reset("a", Some(p)),
            Err(LocusError::InvalidArgument { ref field, .. }) if field == "pose.sigma_xy"
        ));
    }
}
