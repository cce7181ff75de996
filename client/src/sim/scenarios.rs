//! The named scenarios: what fields they need, which robots move how and see what,
//! the ball, and which methods they compare.

use super::engine::Target;
use super::world::{HeadScan, SimBall, SimRobot, View};
use crate::frames::Pose;
use crate::lines::drive::{Crash, DrivePlan, DriveStep, OdometryDrift, Route, drive};
use crate::noise::NoiseModel;
use crate::proto;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A scenario by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Scenario {
    /// Robots on an existing field (--field), random walks, rolling ball.
    Free,
    /// The paper's Experiment A: two robots, one flag each, and the ball.
    ExperimentA,
    /// Experiment B: one robot sees a flag, the other a goal, both the ball.
    ExperimentB,
    /// Experiment C: self-localization with and without the modeled ball.
    ExperimentC,
    /// Five robots walking, heads scanning, the ball kicked around.
    Match,
    /// One walking robot carried 2 m and turned 90° halfway through.
    Kidnap,
    /// Border-line robots on the walled field, EKF against fixed gains.
    Border,
    /// Many random trials (--trials): 2–4 still robots, each seeing the ball and one
    /// landmark, against both fusion modes and a batch maximum-likelihood reference.
    Placements,
    /// Many random self-localization trials (--trials): one robot at a random pose,
    /// head scanning, walking and turning; MCL without and with an initial pose, and
    /// the border-line EKF and fixed gains on the walled field; pose error and NEES
    /// after 1 s and at the end.
    Poses,
}

impl Scenario {
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Free => "free",
            Scenario::ExperimentA => "experiment-a",
            Scenario::ExperimentB => "experiment-b",
            Scenario::ExperimentC => "experiment-c",
            Scenario::Match => "match",
            Scenario::Kidnap => "kidnap",
            Scenario::Border => "border",
            Scenario::Placements => "placements",
            Scenario::Poses => "poses",
        }
    }

    /// Default duration (s) and frame rate (Hz).
    pub fn defaults(self) -> (f64, f64) {
        match self {
            Scenario::ExperimentA | Scenario::ExperimentB => (2.0, 30.0),
            Scenario::Placements => (1.0, 30.0),
            Scenario::ExperimentC | Scenario::Poses => (3.0, 30.0),
            Scenario::Match | Scenario::Free => (20.0, 30.0),
            Scenario::Kidnap => (10.0, 30.0),
            Scenario::Border => (120.0, 10.0),
        }
    }
}

/// How a robot is registered on one method's field.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    pub localizer: proto::LocalizerKind,
    pub initial_pose: Option<Pose>,
    pub ignore_modeled_ball: bool,
    /// False for a robot that cannot localize by design (registered without an
    /// initial pose and seeing one landmark only, without the modeled ball): its
    /// "never converged" is expected, not a failure.
    pub expected_to_converge: bool,
}

/// The start of the ids of a `free` run's robots: they join a field others use, so
/// the run's tag (when it has one) keeps two runs' robots apart and lets an
/// interrupted run find its own.
pub fn free_robot_prefix(run_tag: &str) -> String {
    match run_tag {
        "" => "sim-".into(),
        tag => format!("sim-{tag}-"),
    }
}

/// One compared method: a field (created by the scenario unless `existing`), and how
/// each robot is registered there.
#[derive(Debug, Clone)]
pub struct Method {
    pub name: String,
    pub target: Target,
    pub preset: String,
    pub fusion: proto::BallFusionMode,
    pub existing: bool,
    pub registrations: Vec<Registration>,
}

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct Plan {
    pub robots: Vec<SimRobot>,
    pub robot_ids: Vec<String>,
    pub ball: SimBall,
    pub methods: Vec<Method>,
    /// Convergence is counted from here (a kidnapping), s.
    pub disturbed_at: f64,
    /// What a kidnapping is called in the plots: "crash" unless the scenario is one.
    pub crash_name: &'static str,
}

impl Plan {
    /// Whether every robot and the ball stand still the whole run (the experiments),
    /// so a batch ML with one pose per robot describes the frames.
    pub fn is_still(&self) -> bool {
        let (_, v) = self.ball.at(0.0);
        self.ball.kick_times().is_empty()
            && v == (0.0, 0.0)
            && self.robots.iter().all(|r| {
                r.head.amplitude_rad == 0.0 && r.steps.iter().all(|s| s.truth == r.steps[0].truth)
            })
    }

    /// Disturbances for the plots: every kick of the ball and every crash (or
    /// kidnapping) of a robot, (time s, label), in time order.
    pub fn events(&self) -> Vec<(f64, String)> {
        let mut v: Vec<(f64, String)> = self
            .ball
            .kick_times()
            .into_iter()
            .map(|t| (t, "kick".to_string()))
            .collect();
        for r in &self.robots {
            for s in r.steps.iter().filter(|s| s.crashed) {
                v.push((s.time_s, format!("{} {}", self.crash_name, r.id)));
            }
        }
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        v
    }
}

/// Scenario settings from the command line.
#[derive(Debug, Clone)]
pub struct PlanOptions {
    pub field_id: String,
    pub robots: Option<usize>,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub seed: u64,
    /// Unique to the run (`cleanup::run_tag`), in every field id the plan creates.
    pub run_tag: String,
}

fn still(pose: Pose, o: &PlanOptions) -> Vec<DriveStep> {
    let n = (o.duration_s * o.rate_hz).round() as usize;
    (1..=n)
        .map(|k| DriveStep {
            time_s: k as f64 / o.rate_hz,
            truth: pose,
            odometry: proto::Odometry::default(),
            crashed: false,
        })
        .collect()
}

/// A legged robot walking `route` from `start` for `duration_s` at `rate_hz`, with
/// its odometry drifting and slipping.
pub(crate) fn walking(
    route: &Route,
    start: Pose,
    (duration_s, rate_hz): (f64, f64),
    crashes: Vec<Crash>,
    rng: &mut StdRng,
) -> Vec<DriveStep> {
    let plan = DrivePlan {
        duration_s,
        rate_hz,
        crashes,
        drift: OdometryDrift {
            scale_error: 0.02,
            heading_drift_per_m: 0.02,
            slip_probability: 0.02,
            slip_share: 0.3,
        },
        noise: NoiseModel::default(),
    };
    drive(route, start, &plan, rng)
}

/// A random route inside `area` (x_min, x_max, y_min, y_max), walked by a legged robot.
pub(crate) fn random_route(area: (f64, f64, f64, f64), rng: &mut StdRng) -> Route {
    Route {
        waypoints: (0..12)
            .map(|_| {
                (
                    rng.random_range(area.0..area.1),
                    rng.random_range(area.2..area.3),
                )
            })
            .collect(),
        speed_mps: 0.25,
        turn_rate: 1.5,
        reach_m: 0.15,
    }
}

fn viewer(
    id: &str,
    pose: Pose,
    flags: &[&str],
    goals: &[&str],
    o: &PlanOptions,
    rate_offset: f64,
) -> SimRobot {
    SimRobot {
        id: id.into(),
        steps: still(pose, o),
        rate_hz: o.rate_hz,
        offset_s: rate_offset,
        view: View::Only {
            flags: flags.iter().map(|s| s.to_string()).collect(),
            goals: goals.iter().map(|s| s.to_string()).collect(),
            ball: true,
        },
        head: HeadScan::default(),
        initial_pose: None,
    }
}

fn mcl(initial: Option<Pose>, ignore_modeled_ball: bool) -> Registration {
    Registration {
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: initial,
        ignore_modeled_ball,
        expected_to_converge: true,
    }
}

fn method(
    name: &str,
    field_id: String,
    preset: &str,
    fusion: proto::BallFusionMode,
    robots: &[SimRobot],
    ignore_modeled_ball: bool,
) -> Method {
    Method {
        name: name.into(),
        target: Target {
            field_id,
            robot_ids: robots.iter().map(|r| r.id.clone()).collect(),
        },
        preset: preset.into(),
        fusion,
        existing: false,
        registrations: robots
            .iter()
            .map(|r| mcl(r.initial_pose, ignore_modeled_ball))
            .collect(),
    }
}

const FOUR_LEGGED: &str = locus_field::presets::FOUR_LEGGED_2005;

/// Builds the plan of `scenario`; None for `Border`, `Placements` and `Poses`, which
/// have their own runs (`lines::run`, `placements`). `area`: the field-line rectangle of the field the free scenario
/// runs on.
pub fn plan(scenario: Scenario, o: &PlanOptions, area: (f64, f64, f64, f64)) -> Option<Plan> {
    let mut rng = StdRng::seed_from_u64(o.seed ^ 0x5151);
    let prefix = match o.run_tag.as_str() {
        "" => format!("sim-{}-{}", scenario.name(), o.seed),
        tag => format!("sim-{}-{}-{tag}", scenario.name(), o.seed),
    };
    let relations = proto::BallFusionMode::PerceptRelations;
    let merge = proto::BallFusionMode::BeliefMerge;
    let pose = |x, y, theta| Pose { x, y, theta };
    Some(match scenario {
        Scenario::Border | Scenario::Placements | Scenario::Poses => return None,
        Scenario::ExperimentA | Scenario::ExperimentB | Scenario::ExperimentC => {
            let (robots, ball) = match scenario {
                Scenario::ExperimentB => (
                    vec![
                        viewer(
                            "r1",
                            pose(0.2, 0.5, 0.35),
                            &["sky-blue-over-pink"],
                            &[],
                            o,
                            0.0,
                        ),
                        viewer(
                            "r2",
                            pose(0.8, -0.2, 0.2),
                            &[],
                            &["sky-blue-goal"],
                            o,
                            0.001,
                        ),
                    ],
                    (1.8, 0.3),
                ),
                _ => (
                    vec![
                        viewer(
                            "r1",
                            pose(-0.5, -0.4, 1.5),
                            &["yellow-over-pink"],
                            &[],
                            o,
                            0.0,
                        ),
                        viewer(
                            "r2",
                            pose(0.5, -0.4, 1.6),
                            &["sky-blue-over-pink"],
                            &[],
                            o,
                            0.001,
                        ),
                    ],
                    (0.0, 0.6),
                ),
            };
            // Experiment C compares MCL with and without the shared ball on one
            // percept-relations field each; A and B compare the ball fusion modes.
            let (first, second, suffix, second_fusion, second_ignores_ball) =
                if scenario == Scenario::ExperimentC {
                    (
                        "with modeled ball",
                        "without modeled ball",
                        "without",
                        relations,
                        true,
                    )
                } else {
                    ("percept relations", "belief merge", "merge", merge, false)
                };
            let mut methods = vec![
                method(
                    first,
                    prefix.clone(),
                    FOUR_LEGGED,
                    relations,
                    &robots,
                    false,
                ),
                method(
                    second,
                    format!("{prefix}-{suffix}"),
                    FOUR_LEGGED,
                    second_fusion,
                    &robots,
                    second_ignores_ball,
                ),
            ];
            // Every robot starts without a pose and sees one landmark: in A and B
            // (which measure the ball) no robot can localize; in C only with the
            // modeled ball as a second landmark.
            let hopeless = if scenario == Scenario::ExperimentC {
                &mut methods[1..]
            } else {
                &mut methods[..]
            };
            for m in hopeless {
                for r in &mut m.registrations {
                    r.expected_to_converge = false;
                }
            }
            Plan {
                robot_ids: robots.iter().map(|r| r.id.clone()).collect(),
                robots,
                ball: SimBall::still(ball),
                methods,
                disturbed_at: 0.0,
                crash_name: "crash",
            }
        }
        Scenario::Match | Scenario::Free => {
            let n = o
                .robots
                .unwrap_or(if scenario == Scenario::Match { 5 } else { 4 })
                .max(1);
            let inner = (area.0 + 0.4, area.1 - 0.4, area.2 + 0.4, area.3 - 0.4);
            // On the shared field of `free` the run's robots carry its tag.
            let id_prefix = if scenario == Scenario::Free {
                free_robot_prefix(&o.run_tag)
            } else {
                "sim-".to_string()
            };
            let robots: Vec<SimRobot> = (0..n)
                .map(|i| {
                    let start = pose(
                        rng.random_range(inner.0..inner.1),
                        rng.random_range(inner.2..inner.3),
                        rng.random_range(-3.1..3.1),
                    );
                    let route = random_route(inner, &mut rng);
                    SimRobot {
                        id: format!("{id_prefix}{}", i + 1),
                        steps: walking(
                            &route,
                            start,
                            (o.duration_s, o.rate_hz),
                            Vec::new(),
                            &mut rng,
                        ),
                        rate_hz: o.rate_hz,
                        offset_s: i as f64 * 0.003,
                        view: View::Camera,
                        head: HeadScan {
                            amplitude_rad: 50f64.to_radians(),
                            period_s: 2.0 + 0.3 * i as f64,
                        },
                        initial_pose: Some(start),
                    }
                })
                .collect();
            let mut ball = SimBall::rolling((0.0, 0.0), (0.6, 0.3), 0.4);
            let mut t = 4.0;
            while t < o.duration_s {
                let (p, _) = ball.at(t);
                let aim = (
                    rng.random_range(inner.0..inner.1),
                    rng.random_range(inner.2..inner.3),
                );
                let (dx, dy) = (aim.0 - p.0, aim.1 - p.1);
                let d = dx.hypot(dy).max(0.1);
                // Fast enough to get about there under rolling friction: v² = 2·a·d.
                let speed = (2.0 * 0.4 * d).sqrt().min(2.0);
                ball.kick(t, (speed * dx / d, speed * dy / d));
                t += 4.0;
            }
            let methods = if scenario == Scenario::Free {
                let mut m = method(
                    "percept relations",
                    o.field_id.clone(),
                    "",
                    relations,
                    &robots,
                    false,
                );
                m.existing = true;
                vec![m]
            } else {
                vec![method(
                    "percept relations",
                    prefix,
                    FOUR_LEGGED,
                    relations,
                    &robots,
                    false,
                )]
            };
            Plan {
                robot_ids: robots.iter().map(|r| r.id.clone()).collect(),
                robots,
                ball,
                methods,
                disturbed_at: 0.0,
                crash_name: "crash",
            }
        }
        Scenario::Kidnap => {
            let centre = (-1.0, 0.0);
            let waypoints: Vec<(f64, f64)> = (0..16)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 16.0;
                    (centre.0 + 0.8 * a.cos(), centre.1 + 0.8 * a.sin())
                })
                .collect();
            let route = Route {
                waypoints,
                speed_mps: 0.25,
                turn_rate: 1.5,
                reach_m: 0.15,
            };
            let start = pose(centre.0 + 0.8, centre.1, std::f64::consts::FRAC_PI_2);
            let at = o.duration_s / 2.0;
            let kidnap = Crash {
                at_s: at,
                dx: 2.0,
                dy: 0.0,
                dtheta: std::f64::consts::FRAC_PI_2,
            };
            let robot = SimRobot {
                id: "walker".into(),
                steps: walking(
                    &route,
                    start,
                    (o.duration_s, o.rate_hz),
                    vec![kidnap],
                    &mut rng,
                ),
                rate_hz: o.rate_hz,
                offset_s: 0.0,
                view: View::Camera,
                head: HeadScan {
                    amplitude_rad: 50f64.to_radians(),
                    period_s: 2.0,
                },
                initial_pose: Some(start),
            };
            let robots = vec![robot];
            Plan {
                robot_ids: vec!["walker".into()],
                methods: vec![method(
                    "mcl",
                    prefix,
                    FOUR_LEGGED,
                    relations,
                    &robots,
                    false,
                )],
                robots,
                ball: SimBall::still((0.5, 0.5)),
                disturbed_at: at,
                crash_name: "kidnap",
            }
        }
    })
}
