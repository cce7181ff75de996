//! Conversions between `locus.v1` messages and domain types. Incoming messages are
//! checked for presence and enum ranges here; numbers are checked by the domain.

use super::status::missing;
use crate::error::LocusError;
use crate::estimate::{BallEstimate, PoseEstimate, Quality};
use crate::field_map::{Color, FieldMap, Goal, Landmark, Wall};
use crate::geometry::{Odometry, Pose2, Rect, Vec2};
use crate::localizer::{LocalizerKind, PoseWithSigma};
use crate::percepts::{
    BallPercept, FlagPerceptInput, FrameInput, GoalPerceptInput, GoalSightingInput, LineSegment,
};
use crate::session::{BallFusionMode, RobotSnapshot, WorldSnapshot};
use locus_proto::v1 as pb;
use nalgebra::{Matrix2, Matrix3};

fn vec2(v: Vec2) -> pb::Vec2 {
    pb::Vec2 { x: v.x, y: v.y }
}

fn arr2(v: [f64; 2]) -> pb::Vec2 {
    pb::Vec2 { x: v[0], y: v[1] }
}

fn req_vec2(v: Option<pb::Vec2>, field: &str) -> Result<Vec2, LocusError> {
    v.map(|v| Vec2::new(v.x, v.y)).ok_or_else(|| missing(field))
}

fn req_arr2(v: Option<pb::Vec2>, field: &str) -> Result<[f64; 2], LocusError> {
    req_vec2(v, field).map(|v| [v.x, v.y])
}

fn rect(r: &Rect) -> pb::Rect {
    pb::Rect {
        x_min: r.x_min,
        x_max: r.x_max,
        y_min: r.y_min,
        y_max: r.y_max,
    }
}

fn req_rect(r: Option<pb::Rect>, field: &str) -> Result<Rect, LocusError> {
    r.map(|r| Rect {
        x_min: r.x_min,
        x_max: r.x_max,
        y_min: r.y_min,
        y_max: r.y_max,
    })
    .ok_or_else(|| missing(field))
}

fn color_to_proto(c: Color) -> i32 {
    (match c {
        Color::Unspecified => pb::Color::Unspecified,
        Color::SkyBlue => pb::Color::SkyBlue,
        Color::Yellow => pb::Color::Yellow,
        Color::Pink => pb::Color::Pink,
        Color::Blue => pb::Color::Blue,
        Color::White => pb::Color::White,
        Color::Green => pb::Color::Green,
        Color::Orange => pb::Color::Orange,
    }) as i32
}

fn color_from_proto(v: i32, field: &str) -> Result<Color, LocusError> {
    Ok(
        match pb::Color::try_from(v).map_err(|_| unknown_enum(field, v))? {
            pb::Color::Unspecified => Color::Unspecified,
            pb::Color::SkyBlue => Color::SkyBlue,
            pb::Color::Yellow => Color::Yellow,
            pb::Color::Pink => Color::Pink,
            pb::Color::Blue => Color::Blue,
            pb::Color::White => Color::White,
            pb::Color::Green => Color::Green,
            pb::Color::Orange => Color::Orange,
        },
    )
}

fn unknown_enum(field: &str, v: i32) -> LocusError {
    LocusError::invalid(field, format!("unknown enum value {v}"))
}

pub fn map_to_proto(m: &FieldMap) -> pb::FieldMap {
    pb::FieldMap {
        preset: m.preset.clone().unwrap_or_default(),
        carpet: Some(rect(&m.carpet)),
        field_lines: Some(rect(&m.field_lines)),
        ball_radius: m.ball_radius,
        landmarks: m
            .landmarks
            .iter()
            .map(|l| pb::Landmark {
                id: l.id.clone(),
                position: Some(arr2(l.position)),
                radius: l.radius,
                height: l.height,
                top_color: color_to_proto(l.top_color),
                bottom_color: color_to_proto(l.bottom_color),
            })
            .collect(),
        goals: m
            .goals
            .iter()
            .map(|g| pb::Goal {
                id: g.id.clone(),
                color: color_to_proto(g.color),
                left_post: Some(arr2(g.left_post)),
                right_post: Some(arr2(g.right_post)),
                depth: g.depth,
                height: g.height,
            })
            .collect(),
        walls: m
            .walls
            .iter()
            .map(|w| pb::Wall {
                start: Some(arr2(w.start)),
                end: Some(arr2(w.end)),
                height: w.height,
                color: color_to_proto(w.color),
            })
            .collect(),
    }
}

/// A custom map as a client sent it; `FieldMap::validate` checks its numbers later.
pub fn map_from_proto(m: pb::FieldMap) -> Result<FieldMap, LocusError> {
    let mut landmarks = Vec::with_capacity(m.landmarks.len());
    for (i, l) in m.landmarks.into_iter().enumerate() {
        let f = format!("map.landmarks[{i}]");
        landmarks.push(Landmark {
            position: req_arr2(l.position, &format!("{f}.position"))?,
            radius: l.radius,
            height: l.height,
            top_color: color_from_proto(l.top_color, &format!("{f}.top_color"))?,
            bottom_color: color_from_proto(l.bottom_color, &format!("{f}.bottom_color"))?,
            id: l.id,
        });
    }
    let mut goals = Vec::with_capacity(m.goals.len());
    for (i, g) in m.goals.into_iter().enumerate() {
        let f = format!("map.goals[{i}]");
        goals.push(Goal {
            color: color_from_proto(g.color, &format!("{f}.color"))?,
            left_post: req_arr2(g.left_post, &format!("{f}.left_post"))?,
            right_post: req_arr2(g.right_post, &format!("{f}.right_post"))?,
            depth: g.depth,
            height: g.height,
            id: g.id,
        });
    }
    let mut walls = Vec::with_capacity(m.walls.len());
    for (i, w) in m.walls.into_iter().enumerate() {
        let f = format!("map.walls[{i}]");
        walls.push(Wall {
            start: req_arr2(w.start, &format!("{f}.start"))?,
            end: req_arr2(w.end, &format!("{f}.end"))?,
            height: w.height,
            color: color_from_proto(w.color, &format!("{f}.color"))?,
        });
    }
    Ok(FieldMap {
        preset: None,
        carpet: req_rect(m.carpet, "map.carpet")?,
        field_lines: req_rect(m.field_lines, "map.field_lines")?,
        ball_radius: m.ball_radius,
        landmarks,
        goals,
        walls,
    })
}

pub fn fusion_from_proto(v: i32) -> Result<BallFusionMode, LocusError> {
    match pb::BallFusionMode::try_from(v).map_err(|_| unknown_enum("ball_fusion", v))? {
        pb::BallFusionMode::Unspecified | pb::BallFusionMode::PerceptRelations => {
            Ok(BallFusionMode::PerceptRelations)
        }
        pb::BallFusionMode::BeliefMerge => Ok(BallFusionMode::BeliefMerge),
    }
}

pub fn fusion_to_proto(m: BallFusionMode) -> i32 {
    (match m {
        BallFusionMode::PerceptRelations => pb::BallFusionMode::PerceptRelations,
        BallFusionMode::BeliefMerge => pb::BallFusionMode::BeliefMerge,
    }) as i32
}

pub fn localizer_from_proto(v: i32) -> Result<LocalizerKind, LocusError> {
    match pb::LocalizerKind::try_from(v).map_err(|_| unknown_enum("localizer", v))? {
        pb::LocalizerKind::Unspecified | pb::LocalizerKind::Mcl => Ok(LocalizerKind::Mcl),
        pb::LocalizerKind::BorderKalman => Ok(LocalizerKind::BorderKalman),
        pb::LocalizerKind::BorderFixedGain => Ok(LocalizerKind::BorderFixedGain),
    }
}

pub fn localizer_to_proto(k: LocalizerKind) -> i32 {
    (match k {
        LocalizerKind::Mcl => pb::LocalizerKind::Mcl,
        LocalizerKind::BorderKalman => pb::LocalizerKind::BorderKalman,
        LocalizerKind::BorderFixedGain => pb::LocalizerKind::BorderFixedGain,
    }) as i32
}

pub fn pose_with_sigma_from_proto(
    p: pb::PoseWithSigma,
    field: &str,
) -> Result<PoseWithSigma, LocusError> {
    let pose = p.pose.ok_or_else(|| missing(&format!("{field}.pose")))?;
    Ok(PoseWithSigma {
        pose: Pose2::new(pose.x, pose.y, pose.theta),
        sigma_xy: p.sigma_xy,
        sigma_theta: p.sigma_theta,
    })
}

pub fn frame_from_proto(f: &pb::Frame) -> Result<FrameInput, LocusError> {
    let mut border_lines = Vec::with_capacity(f.border_lines.len());
    for (i, s) in f.border_lines.iter().enumerate() {
        border_lines.push(LineSegment {
            start: req_vec2(s.start, &format!("border_lines[{i}].start"))?,
            end: req_vec2(s.end, &format!("border_lines[{i}].end"))?,
        });
    }
    let odometry = f.odometry.map_or(Odometry::default(), |o| Odometry {
        dx: o.dx,
        dy: o.dy,
        dtheta: o.dtheta,
    });
    Ok(FrameInput {
        sequence: f.sequence,
        capture_time_us: f.capture_time_us,
        odometry,
        ball: f.ball.map(|b| BallPercept {
            bearing: b.bearing,
            distance: b.distance,
        }),
        flags: f
            .flags
            .iter()
            .map(|p| FlagPerceptInput {
                landmark_id: p.landmark_id.clone(),
                left_bearing: p.left_bearing,
                right_bearing: p.right_bearing,
                distance: p.distance,
            })
            .collect(),
        goals: f
            .goals
            .iter()
            .map(|g| GoalPerceptInput {
                goal_id: g.goal_id.clone(),
                left_post_bearing: g.left_post_bearing,
                right_post_bearing: g.right_post_bearing,
            })
            .collect(),
        border_lines,
        goal_sighting: f.goal_sighting.as_ref().map(|s| GoalSightingInput {
            goal_id: s.goal_id.clone(),
            bearing: s.bearing,
        }),
    })
}

fn pose2(p: &Pose2) -> pb::Pose2 {
    pb::Pose2 {
        x: p.x,
        y: p.y,
        theta: p.theta,
    }
}

fn cov2(c: &Matrix2<f64>) -> pb::Covariance2 {
    pb::Covariance2 {
        xx: c[(0, 0)],
        xy: c[(0, 1)],
        yy: c[(1, 1)],
    }
}

fn cov3(c: &Matrix3<f64>) -> pb::Covariance3 {
    pb::Covariance3 {
        xx: c[(0, 0)],
        xy: c[(0, 1)],
        xt: c[(0, 2)],
        yy: c[(1, 1)],
        yt: c[(1, 2)],
        tt: c[(2, 2)],
    }
}

fn quality(q: Quality) -> i32 {
    (match q {
        Quality::Unknown => pb::Quality::Unknown,
        Quality::Poor => pb::Quality::Poor,
        Quality::Ok => pb::Quality::Ok,
        Quality::Good => pb::Quality::Good,
    }) as i32
}

pub fn pose_estimate(e: &PoseEstimate) -> pb::PoseEstimate {
    pb::PoseEstimate {
        pose: Some(pose2(&e.pose)),
        covariance: Some(cov3(&e.covariance)),
        entropy_bits: e.entropy_bits,
        quality: quality(e.quality),
    }
}

pub fn ball_estimate(b: &BallEstimate) -> pb::BallEstimate {
    pb::BallEstimate {
        available: b.available,
        position: Some(vec2(b.position)),
        velocity: Some(vec2(b.velocity)),
        covariance: Some(cov2(&b.covariance)),
        modes: b
            .modes
            .iter()
            .map(|m| pb::BallMode {
                position: Some(vec2(m.position)),
                covariance: Some(cov2(&m.covariance)),
                weight: m.weight,
            })
            .collect(),
        entropy_bits: b.entropy_bits,
        last_update_us: b.last_update_us,
    }
}

pub fn robot_state(field_id: &str, r: &RobotSnapshot) -> pb::RobotState {
    pb::RobotState {
        field_id: field_id.to_string(),
        robot_id: r.robot_id.clone(),
        team: r.team.clone(),
        localizer: localizer_to_proto(r.kind),
        pose: Some(pose_estimate(&r.pose)),
        frames: r.frames,
        last_sequence: r.last_sequence,
        last_capture_time_us: r.last_capture_time_us,
        particles: r
            .particles
            .iter()
            .map(|(p, w)| pb::PoseParticle {
                pose: Some(pose2(p)),
                weight: *w,
            })
            .collect(),
    }
}

pub fn world(field_id: &str, w: &WorldSnapshot, server_time_us: u64) -> pb::World {
    pb::World {
        field_id: field_id.to_string(),
        robots: w.robots.iter().map(|r| robot_state(field_id, r)).collect(),
        ball: Some(ball_estimate(&w.ball)),
        ball_particles: w
            .ball_particles
            .iter()
            .map(|(p, weight)| pb::BallParticle {
                position: Some(vec2(*p)),
                weight: *weight,
            })
            .collect(),
        server_time_us,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;

    #[test]
    fn maps_round_trip_through_proto() {
        for name in presets::PRESET_NAMES {
            let mut map = presets::preset(name).unwrap();
            let back = map_from_proto(map_to_proto(&map)).unwrap();
            map.preset = None;
            assert_eq!(back, map);
        }
    }

    #[test]
    fn missing_parts_and_bad_enums_are_named() {
        let mut m = map_to_proto(&presets::four_legged_2005());
        m.goals[1].left_post = None;
        let e = map_from_proto(m).unwrap_err();
        assert!(e.to_string().starts_with("map.goals[1].left_post:"), "{e}");
        assert!(
            fusion_from_proto(99)
                .unwrap_err()
                .to_string()
                .starts_with("ball_fusion:")
        );
        let frame = pb::Frame {
            border_lines: vec![pb::LineSegment {
                start: None,
                end: None,
            }],
            ..Default::default()
        };
        let e = frame_from_proto(&frame).unwrap_err();
        assert!(e.to_string().starts_with("border_lines[0].start:"), "{e}");
    }
}
