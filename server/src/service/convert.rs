//! Conversions between `locus.v1` messages and domain types. Incoming messages are
//! checked for presence and enum ranges here; numbers are checked by the domain.

use super::status::missing;
use crate::ball::fusion::BallFusionMode;
use crate::error::LocusError;
use crate::estimate::{BallEstimate, PoseEstimate, Quality};
use crate::frame::{
    BallPercept, FlagPerceptInput, FrameInput, GoalPerceptInput, GoalSightingInput, LineSegment,
};
use crate::localizer::{LocalizerKind, PoseBelief};
use crate::session::WorldSnapshot;
use crate::session::robot::RobotSnapshot;
use locus_field::geometry::Odometry;
use locus_field::map::FieldMap;
use locus_proto::convert::{self, pose2, req_vec2, vec2};
use locus_proto::v1 as pb;
use nalgebra::{Matrix2, Matrix3};

/// A custom map as a client sent it; `FieldMap::validate` checks its numbers later.
/// A preset name in it is not believed: the map is custom.
pub(crate) fn map_from_proto(m: pb::FieldMap) -> Result<FieldMap, LocusError> {
    let mut map = convert::map_from_proto(m)?;
    map.preset = None;
    Ok(map)
}

fn unknown_enum(field: &str, v: i32) -> LocusError {
    convert::unknown_enum(field, v).into()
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
) -> Result<PoseBelief, LocusError> {
    let pose = p.pose.ok_or_else(|| missing(&format!("{field}.pose")))?;
    PoseBelief::from_sigmas(
        field,
        convert::pose2_from_proto(&pose),
        p.sigma_xy,
        p.sigma_theta,
    )
}

pub fn frame_from_proto(f: &pb::Frame) -> Result<FrameInput, LocusError> {
    let mut border_lines = Vec::with_capacity(f.border_lines.len());
    for (i, s) in f.border_lines.iter().enumerate() {
        border_lines.push(LineSegment {
            start: req_vec2(s.start, &format!("border_lines[{i}].start"))?,
            end: req_vec2(s.end, &format!("border_lines[{i}].end"))?,
        });
    }
    let odometry = f
        .odometry
        .map_or(Odometry::default(), |o| convert::odometry_from_proto(&o));
    Ok(FrameInput {
        sequence: f.sequence,
        capture_time_us: f.capture_time_us,
        boot_id: f.boot_id,
        odometry,
        ball: f.ball.map(|b| BallPercept {
            bearing: b.bearing,
            distance: b.distance,
            width_derived: b.distance_from_width,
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
        last_border_lines: r
            .last_border_lines
            .iter()
            .map(|l| pb::LineSegment {
                start: Some(vec2(l.start)),
                end: Some(vec2(l.end)),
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
    use locus_field::presets;

    #[test]
    fn missing_parts_and_bad_enums_are_named() {
        let mut m = convert::map_to_proto(&presets::four_legged_2005());
        m.goals[1].left_post = None;
        let e = map_from_proto(m).unwrap_err();
        assert!(e.to_string().starts_with("map.goals[1].left_post:"), "{e}");
        let m = convert::map_to_proto(&presets::four_legged_2005());
        assert_eq!(
            map_from_proto(m).unwrap().preset,
            None,
            "a sent preset name is not believed"
        );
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

    /// How the client measured the ball distance reaches the filters (its σ follows).
    #[test]
    fn a_ball_sized_by_its_width_stays_so() {
        for sized in [false, true] {
            let frame = pb::Frame {
                ball: Some(pb::BallPercept {
                    bearing: 0.2,
                    distance: 3.5,
                    distance_from_width: sized,
                }),
                ..Default::default()
            };
            let ball = frame_from_proto(&frame).unwrap().ball.unwrap();
            assert_eq!((ball.distance, ball.width_derived), (3.5, sized));
        }
    }
}
