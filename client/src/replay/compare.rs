//! How far a replay's estimates are from the recorded ones: per robot (position and
//! heading) and per field (the ball), median and max, and how many are identical.

use crate::proto;
use crate::sim::placements::quantile;
use locus_field::geometry::normalize_angle;
use serde::Serialize;
use std::collections::BTreeMap;

/// Median and max of some distances.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub median: f64,
    pub max: f64,
}

impl Spread {
    fn of(v: &[f64]) -> Option<Self> {
        Some(Self {
            median: quantile(v, 0.5)?,
            max: v.iter().copied().fold(0.0, f64::max),
        })
    }
}

/// One robot's estimates compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotDiff {
    pub field_id: String,
    pub robot_id: String,
    pub estimates: usize,
    /// Estimates equal to the recorded ones in every number.
    pub identical: usize,
    /// Distance of the pose positions, m.
    pub position_m: Option<Spread>,
    /// Difference of the headings, rad.
    pub heading_rad: Option<Spread>,
}

/// One field's ball compared (over every estimate of the field where both had one).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BallDiff {
    pub field_id: String,
    pub estimates: usize,
    /// Estimates where one side had a ball and the other not.
    pub availability_differs: usize,
    pub position_m: Option<Spread>,
}

#[derive(Default)]
struct Acc {
    estimates: usize,
    identical: usize,
    position: Vec<f64>,
    heading: Vec<f64>,
}

#[derive(Default)]
struct BallAcc {
    estimates: usize,
    availability_differs: usize,
    position: Vec<f64>,
}

/// Collects pairs of (recorded, replayed) estimates, keyed by the recorded ids.
#[derive(Default)]
pub struct Comparison {
    robots: BTreeMap<(String, String), Acc>,
    balls: BTreeMap<String, BallAcc>,
}

/// An estimate without what legitimately differs between runs: the field id (a
/// replay may run under another) and the ball's last update, a server receive time.
fn comparable(e: &proto::Estimate) -> proto::Estimate {
    let mut e = e.clone();
    e.field_id.clear();
    if let Some(b) = e.ball.as_mut() {
        b.last_update_us = 0;
    }
    e
}

fn xy(p: &proto::Pose2) -> (f64, f64) {
    (p.x, p.y)
}

impl Comparison {
    pub fn add(&mut self, field_id: &str, recorded: &proto::Estimate, replayed: &proto::Estimate) {
        let acc = self
            .robots
            .entry((field_id.to_string(), recorded.robot_id.clone()))
            .or_default();
        acc.estimates += 1;
        if comparable(recorded) == comparable(replayed) {
            acc.identical += 1;
        }
        let pose = |e: &proto::Estimate| e.pose.and_then(|p| p.pose);
        if let (Some(a), Some(b)) = (pose(recorded), pose(replayed)) {
            let ((ax, ay), (bx, by)) = (xy(&a), xy(&b));
            acc.position.push((ax - bx).hypot(ay - by));
            acc.heading.push(normalize_angle(a.theta - b.theta).abs());
        }
        let ball = self.balls.entry(field_id.to_string()).or_default();
        ball.estimates += 1;
        let seen = |e: &proto::Estimate| {
            e.ball
                .as_ref()
                .filter(|b| b.available)
                .and_then(|b| b.position)
        };
        match (seen(recorded), seen(replayed)) {
            (Some(a), Some(b)) => ball.position.push((a.x - b.x).hypot(a.y - b.y)),
            (None, None) => {}
            _ => ball.availability_differs += 1,
        }
    }

    pub fn robots(&self) -> Vec<RobotDiff> {
        self.robots
            .iter()
            .map(|((field_id, robot_id), a)| RobotDiff {
                field_id: field_id.clone(),
                robot_id: robot_id.clone(),
                estimates: a.estimates,
                identical: a.identical,
                position_m: Spread::of(&a.position),
                heading_rad: Spread::of(&a.heading),
            })
            .collect()
    }

    pub fn balls(&self) -> Vec<BallDiff> {
        self.balls
            .iter()
            .map(|(field_id, b)| BallDiff {
                field_id: field_id.clone(),
                estimates: b.estimates,
                availability_differs: b.availability_differs,
                position_m: Spread::of(&b.position),
            })
            .collect()
    }
}
