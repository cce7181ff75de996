//! A border-line robot driving a waypoint route on a walled field: true poses at a
//! fixed rate, the odometry it reports (noisy, with a heading drift and a scale error
//! constant over the run), and crashes that move it without the odometry noticing.

use crate::frames::{Pose, normalize_angle, odometry_between};
use crate::noise::{NoiseModel, noisy_odometry};
use crate::proto;
use rand::Rng;

/// How the robot moves: forward speed, turn rate, when it counts as at a waypoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub waypoints: Vec<(f64, f64)>,
    pub speed_mps: f64,
    pub turn_rate: f64,
    pub reach_m: f64,
}

/// The border-line robot's walking speed (m/s) and turn rate (rad/s).
pub const BORDER_GAIT: (f64, f64) = (0.5, 0.8);

impl Route {
    /// A zigzag between the side walls of a field of half-size `xmax` × `ymax`, so the
    /// camera faces a wall most of the time; back and forth along the field.
    pub fn zigzag(xmax: f64, ymax: f64) -> Self {
        let (x0, y0) = (xmax - 1.0, ymax - 1.2);
        let n = 6;
        let mut waypoints: Vec<(f64, f64)> = (0..=n)
            .map(|i| {
                let x = -x0 + 2.0 * x0 * i as f64 / n as f64;
                (x, if i % 2 == 0 { y0 } else { -y0 })
            })
            .collect();
        let back: Vec<(f64, f64)> = waypoints
            .iter()
            .rev()
            .skip(1)
            .map(|&(x, y)| (x, -y))
            .collect();
        waypoints.extend(back);
        Self {
            waypoints,
            speed_mps: BORDER_GAIT.0,
            turn_rate: BORDER_GAIT.1,
            reach_m: 0.15,
        }
    }
}

/// The robot is moved by (dx, dy) m and turned by dtheta at `at_s` s, unbeknown to its
/// odometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crash {
    pub at_s: f64,
    pub dx: f64,
    pub dy: f64,
    pub dtheta: f64,
}

/// Systematic odometry errors, constant over a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryDrift {
    /// Reported distance = true distance × (1 + scale_error).
    pub scale_error: f64,
    /// Extra heading the odometry reports per metre driven, rad/m.
    pub heading_drift_per_m: f64,
    /// Probability per step that the feet or wheels slip: the robot moves only
    /// `slip_share` of what its odometry reports.
    pub slip_probability: f64,
    pub slip_share: f64,
}

impl Default for OdometryDrift {
    fn default() -> Self {
        Self {
            scale_error: 0.03,
            heading_drift_per_m: 0.03,
            slip_probability: 0.0,
            slip_share: 0.3,
        }
    }
}

/// One frame's worth of motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveStep {
    pub time_s: f64,
    pub truth: Pose,
    /// What the robot reports since the previous step.
    pub odometry: proto::Odometry,
    /// Whether a crash happened just before this step.
    pub crashed: bool,
}

/// How long and how often, what goes wrong, and how the odometry errs.
#[derive(Debug, Clone, PartialEq)]
pub struct DrivePlan {
    pub duration_s: f64,
    pub rate_hz: f64,
    pub crashes: Vec<Crash>,
    pub drift: OdometryDrift,
    pub noise: NoiseModel,
}

/// Drives `route` from `start` as `plan` says, one step per frame.
pub fn drive(route: &Route, start: Pose, plan: &DrivePlan, rng: &mut impl Rng) -> Vec<DriveStep> {
    let (crashes, drift, noise) = (&plan.crashes, plan.drift, &plan.noise);
    let dt = 1.0 / plan.rate_hz;
    let steps = (plan.duration_s * plan.rate_hz).round() as usize;
    let mut pose = start;
    let mut target = 0;
    let mut out = Vec::with_capacity(steps);
    for k in 1..=steps {
        let t = k as f64 * dt;
        let (tx, ty) = route.waypoints[target % route.waypoints.len()];
        if (tx - pose.x).hypot(ty - pose.y) < route.reach_m {
            target += 1;
        }
        let (tx, ty) = route.waypoints[target % route.waypoints.len()];
        let err = normalize_angle((ty - pose.y).atan2(tx - pose.x) - pose.theta);
        let max_turn = route.turn_rate * dt;
        let (forward, turn) = if err.abs() > 0.15 {
            (0.0, err.clamp(-max_turn, max_turn))
        } else {
            (route.speed_mps * dt, (0.5 * err).clamp(-max_turn, max_turn))
        };
        let commanded = Pose {
            x: pose.x + forward * (pose.theta + 0.5 * turn).cos(),
            y: pose.y + forward * (pose.theta + 0.5 * turn).sin(),
            theta: normalize_angle(pose.theta + turn),
        };
        // The odometry reports the commanded motion; a slip moves the robot less.
        let truth_odo = odometry_between(&pose, &commanded);
        let next = if drift.slip_probability > 0.0 && rng.random::<f64>() < drift.slip_probability {
            let k = drift.slip_share;
            Pose {
                x: pose.x + k * (commanded.x - pose.x),
                y: pose.y + k * (commanded.y - pose.y),
                theta: normalize_angle(pose.theta + k * turn),
            }
        } else {
            commanded
        };
        let mut odo = noisy_odometry(noise, truth_odo, rng);
        odo.dx *= 1.0 + drift.scale_error;
        odo.dy *= 1.0 + drift.scale_error;
        odo.dtheta = normalize_angle(odo.dtheta + drift.heading_drift_per_m * forward);
        pose = next;
        let mut crashed = false;
        for c in crashes.iter() {
            if c.at_s > t - dt && c.at_s <= t {
                pose = Pose {
                    x: pose.x + c.dx,
                    y: pose.y + c.dy,
                    theta: normalize_angle(pose.theta + c.dtheta),
                };
                crashed = true;
            }
        }
        out.push(DriveStep {
            time_s: t,
            truth: pose,
            odometry: odo,
            crashed,
        });
    }
    out
}
