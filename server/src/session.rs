//! A field session: one field's map, its robots with their localizers, and the shared
//! ball belief. A session is updated serially (one frame at a time, behind the lock in
//! `registry::FieldHandle`); different fields are independent.

use crate::ball_model::{BallModel, BallModelParams, UpdateOutcome};
use crate::belief_merge::{EgoBall, field_points, merged_estimate};
use crate::error::LocusError;
use crate::estimate::{BallEstimate, PoseEstimate, Quality, pose_sigmas};
use crate::field_map::FieldMap;
use crate::frame_validation::validate_frame;
use crate::geometry::{Pose2, Vec2};
use crate::ids::check_id;
use crate::localizer::border_kalman::{BorderKalman, BorderKalmanParams, BorderUpdate};
use crate::localizer::dead_reckoning::MotionNoise;
use crate::localizer::mcl::{Mcl, MclParams};
use crate::localizer::{FrameContext, LocalizerKind, PoseWithSigma, SelfLocalizer};
use crate::particle_summary::strided;
use crate::percepts::{Frame, FrameInput};
use crate::relations::{Relation, flag_ball_relation, goal_ball_relation, own_ball_relation};
use crate::sensor_model::SensorModel;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::sync::Arc;
use tracing::debug;

/// How the shared ball model combines what the robots see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BallFusionMode {
    /// Sensor fusion of ball–landmark relations from every robot (the paper's method).
    #[default]
    PerceptRelations,
    /// The paper's baseline: merge the robots' field-frame ball beliefs.
    BeliefMerge,
}

/// Settings a session takes from the server configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionSettings {
    pub sensor_model: SensorModel,
    pub motion_noise: MotionNoise,
    pub ball_model: BallModelParams,
    pub mcl: MclParams,
    pub border_kalman: BorderKalmanParams,
    /// Seeds every random generator of the session (with the field and robot ids).
    pub seed: u64,
    pub max_robots: usize,
    pub max_percepts_per_frame: usize,
}

/// What decides whether a robot's own ball percept may become a relation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct OwnBall {
    /// The localizer reset recently: its pose may be confidently wrong.
    recovering: bool,
    /// The pose of this frame used the modeled ball.
    leaned_on_ball: bool,
}

/// How a robot's localizer is set up at registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSetup {
    pub kind: LocalizerKind,
    pub initial: Option<PoseWithSigma>,
    /// MCL never uses the modeled ball (for with/without comparisons).
    pub ignore_modeled_ball: bool,
}

impl RobotSetup {
    pub fn new(kind: LocalizerKind, initial: Option<PoseWithSigma>) -> Self {
        Self {
            kind,
            initial,
            ignore_modeled_ball: false,
        }
    }
}

struct RobotSession {
    team: String,
    kind: LocalizerKind,
    localizer: Box<dyn SelfLocalizer>,
    frames: u64,
    last_sequence: Option<u64>,
    last_capture_time_us: u64,
    /// The robot's egocentric ball, for BELIEF_MERGE.
    ego_ball: EgoBall,
}

/// A robot as GetWorld and RegisterRobot report it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSnapshot {
    pub robot_id: String,
    pub team: String,
    pub kind: LocalizerKind,
    pub pose: PoseEstimate,
    pub frames: u64,
    pub last_sequence: u64,
    pub last_capture_time_us: u64,
    pub particles: Vec<(Pose2, f64)>,
}

/// The answer to one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutcome {
    pub sequence: u64,
    pub pose: PoseEstimate,
    pub ball: BallEstimate,
    pub teammates: Vec<(String, PoseEstimate)>,
}

/// Everything known about the field at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldSnapshot {
    pub robots: Vec<RobotSnapshot>,
    pub ball: BallEstimate,
    pub ball_particles: Vec<(Vec2, f64)>,
}

/// The field's ball belief: the percept-relation filter or the merged baseline.
enum BallBelief {
    Relations(Box<BallModel>),
    Merged(Vec<(Vec2, f64)>),
}

pub struct FieldSession {
    map: Arc<FieldMap>,
    settings: SessionSettings,
    robots: BTreeMap<String, RobotSession>,
    belief: BallBelief,
    /// The ball estimate after the last frame, shared with every Estimate.
    ball: BallEstimate,
}

fn robot_not_found(robot_id: &str) -> LocusError {
    LocusError::NotFound(format!(
        "robot_id: robot '{robot_id}' is not registered on this field"
    ))
}

/// A stable 64-bit seed from a base seed and a name (FNV-1a).
pub fn seed_for(base: u64, name: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64 ^ base;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Checks a start or reset pose: finite, near the carpet, positive σ.
pub fn validate_pose(field: &str, p: &PoseWithSigma, map: &FieldMap) -> Result<(), LocusError> {
    let margin = 1.0;
    let c = &map.carpet;
    for (name, v, lo, hi) in [
        ("pose.x", p.pose.x, c.x_min - margin, c.x_max + margin),
        ("pose.y", p.pose.y, c.y_min - margin, c.y_max + margin),
        ("pose.theta", p.pose.theta, -PI, PI),
        ("sigma_xy", p.sigma_xy, 0.0, 100.0),
        ("sigma_theta", p.sigma_theta, 0.0, 2.0 * PI),
    ] {
        if !v.is_finite() {
            return Err(LocusError::invalid(
                format!("{field}.{name}"),
                format!("{v} is not a finite number"),
            ));
        }
        if v < lo || v > hi {
            return Err(LocusError::invalid(
                format!("{field}.{name}"),
                format!("{v} is outside [{lo}, {hi}]"),
            ));
        }
    }
    if p.sigma_xy <= 0.0 || p.sigma_theta <= 0.0 {
        return Err(LocusError::invalid(
            format!("{field}.sigma_xy"),
            "sigma_xy and sigma_theta must be greater than 0",
        ));
    }
    Ok(())
}

impl FieldSession {
    pub fn new(map: Arc<FieldMap>, fusion: BallFusionMode, settings: SessionSettings) -> Self {
        let belief =
            match fusion {
                BallFusionMode::PerceptRelations => BallBelief::Relations(Box::new(
                    BallModel::new(settings.ball_model, map.carpet, settings.seed),
                )),
                BallFusionMode::BeliefMerge => BallBelief::Merged(Vec::new()),
            };
        Self {
            map,
            settings,
            robots: BTreeMap::new(),
            belief,
            ball: BallEstimate::unavailable(),
        }
    }

    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    fn make_localizer(&self, robot_id: &str, setup: RobotSetup) -> Box<dyn SelfLocalizer> {
        let RobotSetup {
            kind,
            initial,
            ignore_modeled_ball,
        } = setup;
        match kind {
            LocalizerKind::Mcl => Box::new(Mcl::new(
                MclParams {
                    use_modeled_ball: self.settings.mcl.use_modeled_ball && !ignore_modeled_ball,
                    ..self.settings.mcl
                },
                self.settings.motion_noise,
                self.map.carpet,
                seed_for(self.settings.seed, robot_id),
                initial,
            )),
            LocalizerKind::BorderKalman | LocalizerKind::BorderFixedGain => {
                Box::new(BorderKalman::new(
                    &self.map,
                    self.settings.border_kalman,
                    if kind == LocalizerKind::BorderKalman {
                        BorderUpdate::Ekf
                    } else {
                        BorderUpdate::FixedGain
                    },
                    self.settings.motion_noise,
                    initial,
                ))
            }
        }
    }

    fn snapshot(robot_id: &str, r: &RobotSession, particles: usize) -> RobotSnapshot {
        RobotSnapshot {
            robot_id: robot_id.to_string(),
            team: r.team.clone(),
            kind: r.kind,
            pose: r.localizer.estimate(),
            frames: r.frames,
            last_sequence: r.last_sequence.unwrap_or(0),
            last_capture_time_us: r.last_capture_time_us,
            particles: if particles > 0 {
                r.localizer.sample_particles(particles)
            } else {
                Vec::new()
            },
        }
    }

    pub fn register(
        &mut self,
        robot_id: &str,
        team: &str,
        setup: RobotSetup,
    ) -> Result<RobotSnapshot, LocusError> {
        check_id("robot_id", robot_id)?;
        if !team.is_empty() {
            check_id("team", team)?;
        }
        if let Some(p) = &setup.initial {
            validate_pose("initial_pose", p, &self.map)?;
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
        let localizer = self.make_localizer(robot_id, setup);
        let robot = RobotSession {
            ego_ball: EgoBall::default(),
            team: team.to_string(),
            kind: setup.kind,
            localizer,
            frames: 0,
            last_sequence: None,
            last_capture_time_us: 0,
        };
        let snap = Self::snapshot(robot_id, &robot, 0);
        self.robots.insert(robot_id.to_string(), robot);
        Ok(snap)
    }

    pub fn reset(
        &mut self,
        robot_id: &str,
        pose: Option<PoseWithSigma>,
    ) -> Result<RobotSnapshot, LocusError> {
        if let Some(p) = &pose {
            validate_pose("pose", p, &self.map)?;
        }
        let Some(robot) = self.robots.get_mut(robot_id) else {
            return Err(robot_not_found(robot_id));
        };
        robot.localizer.reset(pose);
        Ok(Self::snapshot(robot_id, robot, 0))
    }

    pub fn unregister(&mut self, robot_id: &str) -> Result<(), LocusError> {
        self.robots
            .remove(robot_id)
            .map(|_| ())
            .ok_or_else(|| robot_not_found(robot_id))
    }

    /// Validates and applies one frame. A rejected frame changes nothing.
    pub fn apply_frame(
        &mut self,
        robot_id: &str,
        input: &FrameInput,
        receive_time_us: u64,
    ) -> Result<FrameOutcome, LocusError> {
        let Some(robot) = self.robots.get_mut(robot_id) else {
            return Err(robot_not_found(robot_id));
        };
        if let Some(last) = robot.last_sequence
            && input.sequence <= last
        {
            return Err(LocusError::invalid(
                "sequence",
                format!(
                    "{} is not after the robot's last sequence {last}",
                    input.sequence
                ),
            ));
        }
        if robot.frames > 0 && input.capture_time_us < robot.last_capture_time_us {
            return Err(LocusError::invalid(
                "capture_time_us",
                format!(
                    "{} is before the robot's previous frame ({})",
                    input.capture_time_us, robot.last_capture_time_us
                ),
            ));
        }
        let frame = validate_frame(
            input,
            &self.map,
            self.settings.max_percepts_per_frame,
            receive_time_us,
        )?;

        let ctx = FrameContext {
            map: &self.map,
            sensor_model: &self.settings.sensor_model,
            ball: &self.ball,
        };
        robot.localizer.apply(&frame, &ctx);
        robot.frames += 1;
        robot.last_sequence = Some(frame.sequence);
        robot.last_capture_time_us = frame.capture_time_us;
        robot.ego_ball.predict(&frame.odometry);
        if let Some(b) = &frame.ball {
            robot.ego_ball.update(b, &self.settings.sensor_model);
        }
        let pose = robot.localizer.estimate();
        // A pose that leaned on the modeled ball must not send the robot's own ball
        // percept back into the ball model without landmarks of its own.
        let own_ball = OwnBall {
            recovering: robot.localizer.recovering(),
            leaned_on_ball: robot.localizer.leans_on_modeled_ball(),
        };
        self.update_ball(&frame, &pose, own_ball);

        let team = self.robots.get(robot_id).map_or("", |r| r.team.as_str());
        let teammates = self
            .robots
            .iter()
            .filter(|(id, r)| id.as_str() != robot_id && !team.is_empty() && r.team == team)
            .map(|(id, r)| (id.clone(), r.localizer.estimate()))
            .collect();
        Ok(FrameOutcome {
            sequence: frame.sequence,
            pose,
            ball: self.ball.clone(),
            teammates,
        })
    }

    /// The percept relations of one frame; with a confident pose (not recovering from
    /// being lost) the robot's own ball percept is one more — when this image holds two
    /// landmarks, or the pose did not lean on the modeled ball.
    fn relations(&self, frame: &Frame, pose: &PoseEstimate, own_ball: OwnBall) -> Vec<Relation> {
        let Some(ball) = &frame.ball else {
            return Vec::new();
        };
        let sm = &self.settings.sensor_model;
        let mut out: Vec<Relation> = frame
            .flags
            .iter()
            .map(|f| flag_ball_relation(&self.map, f, ball, sm))
            .collect();
        out.extend(
            frame
                .goals
                .iter()
                .filter_map(|g| goal_ball_relation(&self.map, g, ball, sm)),
        );
        let p = &self.settings.ball_model;
        let (sigma_xy, sigma_theta) = pose_sigmas(&pose.covariance);
        // A pose that leaned on the modeled ball would feed the ball model its own
        // output, unless this image's two landmarks pin the pose by themselves.
        let landmarks = frame.flags.len()
            + frame
                .goals
                .iter()
                .filter(|g| g.left_post_bearing.is_some() && g.right_post_bearing.is_some())
                .count();
        if (landmarks >= 2 || !own_ball.leaned_on_ball)
            && !own_ball.recovering
            && pose.quality >= Quality::Ok
            && sigma_xy <= p.own_ball_max_sigma_xy
            && sigma_theta <= p.own_ball_max_sigma_theta
        {
            out.push(own_ball_relation(
                &pose.pose,
                sigma_xy,
                sigma_theta,
                ball,
                sm,
            ));
        }
        out
    }

    fn update_ball(&mut self, frame: &Frame, pose: &PoseEstimate, own_ball: OwnBall) {
        match &self.belief {
            BallBelief::Relations(_) => {
                let relations = self.relations(frame, pose, own_ball);
                let BallBelief::Relations(model) = &mut self.belief else {
                    return;
                };
                match model.update(&relations, frame.capture_time_us, frame.receive_time_us) {
                    UpdateOutcome::Applied => self.ball = model.estimate(),
                    UpdateOutcome::TooOld => {
                        debug!(
                            sequence = frame.sequence,
                            "ball relations too old, not used"
                        )
                    }
                    UpdateOutcome::NothingToApply => {}
                }
            }
            BallBelief::Merged(_) => {
                if frame.ball.is_none() {
                    return;
                }
                let samples = self.settings.ball_model.particles;
                let per_robot: Vec<Vec<(Vec2, f64)>> = self
                    .robots
                    .values()
                    .filter(|r| r.ego_ball.seen)
                    .map(|r| field_points(&r.ego_ball, &r.localizer.sample_particles(samples)))
                    .collect();
                let p = &self.settings.ball_model;
                let (estimate, points) = merged_estimate(
                    &per_robot,
                    frame.receive_time_us,
                    p.mode_radius_m,
                    p.mode_weight_threshold,
                );
                self.ball = estimate;
                self.belief = BallBelief::Merged(points);
            }
        }
    }

    /// All robots (in id order) and the ball, with up to `particles` particles each.
    pub fn world(&self, particles: usize) -> WorldSnapshot {
        WorldSnapshot {
            robots: self
                .robots
                .iter()
                .map(|(id, r)| Self::snapshot(id, r, particles))
                .collect(),
            ball: self.ball.clone(),
            ball_particles: match &self.belief {
                BallBelief::Relations(model) => model.sample(particles),
                BallBelief::Merged(points) => strided(points.len(), particles)
                    .map(|i| points[i])
                    .collect(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::Quality;
    use crate::geometry::Odometry;
    use crate::presets::four_legged_2005;

    fn session() -> FieldSession {
        FieldSession::new(
            Arc::new(four_legged_2005()),
            BallFusionMode::PerceptRelations,
            SessionSettings {
                sensor_model: SensorModel::default(),
                motion_noise: MotionNoise::default(),
                ball_model: BallModelParams::default(),
                mcl: MclParams::default(),
                border_kalman: BorderKalmanParams::default(),
                seed: 1,
                max_robots: 2,
                max_percepts_per_frame: 8,
            },
        )
    }

    fn start() -> Option<PoseWithSigma> {
        Some(PoseWithSigma {
            pose: Pose2::new(0.0, 0.0, 0.0),
            sigma_xy: 0.05,
            sigma_theta: 0.05,
        })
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
            Err(LocusError::InvalidArgument { ref field, .. }) if field == "sequence"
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
        p.sigma_xy = f64::NAN;
        assert!(matches!(
            s.reset("a", Some(p)),
            Err(LocusError::InvalidArgument { ref field, .. }) if field == "pose.sigma_xy"
        ));
    }
}
