//! The Foxglove view of a recording: each World snapshot also as a
//! `foxglove.SceneUpdate` (every robot an arrow along its heading on a box with its id
//! above, the ball a sphere) and each estimate also as a `foxglove.PoseInFrame`, so
//! Foxglove's 3D panel draws the match without knowing `locus.v1`. Everything is in
//! the frame named after the field (its field frame, z up), so fields never overlap.

use locus_proto::foxglove as fg;
use locus_proto::v1 as pb;

/// Schema of the `…/scene` channels.
pub(crate) const SCENE_SCHEMA: &str = "foxglove.SceneUpdate";
/// Schema of the `…/<robot>/pose` channels.
pub(crate) const POSE_SCHEMA: &str = "foxglove.PoseInFrame";

/// Diameter of the ball drawn, m (the four-legged league's ball).
const BALL_DIAMETER_M: f64 = 0.086;
/// A robot's box (length, width, height), m: an AIBO's body, roughly.
const ROBOT_BOX_M: (f64, f64, f64) = (0.3, 0.15, 0.1);

/// The entity id of a robot in the scene.
pub(crate) fn robot_entity(robot_id: &str) -> String {
    format!("robot/{robot_id}")
}

/// The entity id of the ball in the scene.
pub(crate) const BALL_ENTITY: &str = "ball";

fn timestamp(time_us: u64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: (time_us / 1_000_000) as i64,
        nanos: ((time_us % 1_000_000) * 1000) as i32,
    }
}

/// A pose at height `z` turned `theta` about the vertical.
fn pose(x: f64, y: f64, z: f64, theta: f64) -> fg::Pose {
    let half = theta / 2.0;
    fg::Pose {
        position: Some(fg::Vector3 { x, y, z }),
        orientation: Some(fg::Quaternion {
            x: 0.0,
            y: 0.0,
            z: half.sin(),
            w: half.cos(),
        }),
    }
}

fn color(r: f64, g: f64, b: f64) -> Option<fg::Color> {
    Some(fg::Color { r, g, b, a: 1.0 })
}

/// The team's colour (blue and red teams, anything else grey).
fn team_color(team: &str) -> Option<fg::Color> {
    match team {
        "blue" => color(0.2, 0.45, 1.0),
        "red" => color(1.0, 0.25, 0.2),
        _ => color(0.6, 0.6, 0.6),
    }
}

fn robot(
    r: &pb::RobotState,
    p: &pb::Pose2,
    frame_id: &str,
    ts: prost_types::Timestamp,
) -> fg::SceneEntity {
    let (length, width, height) = ROBOT_BOX_M;
    fg::SceneEntity {
        timestamp: Some(ts),
        frame_id: frame_id.to_string(),
        id: robot_entity(&r.robot_id),
        metadata: vec![fg::KeyValuePair {
            key: "team".into(),
            value: r.team.clone(),
        }],
        cubes: vec![fg::CubePrimitive {
            pose: Some(pose(p.x, p.y, height / 2.0, p.theta)),
            size: Some(fg::Vector3 {
                x: length,
                y: width,
                z: height,
            }),
            color: team_color(&r.team),
        }],
        arrows: vec![fg::ArrowPrimitive {
            pose: Some(pose(p.x, p.y, height, p.theta)),
            shaft_length: 0.25,
            shaft_diameter: 0.03,
            head_length: 0.08,
            head_diameter: 0.07,
            color: color(1.0, 1.0, 1.0),
        }],
        texts: vec![fg::TextPrimitive {
            pose: Some(pose(p.x, p.y, height + 0.15, 0.0)),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: color(1.0, 1.0, 1.0),
            text: r.robot_id.clone(),
        }],
        ..Default::default()
    }
}

/// The scene of one World snapshot: everything drawn before is replaced (a deletion
/// of all, then the robots with a pose and the ball when it is known).
pub(crate) fn scene(world: &pb::World, time_us: u64) -> fg::SceneUpdate {
    let ts = timestamp(time_us);
    let frame_id = world.field_id.as_str();
    let mut entities: Vec<fg::SceneEntity> = world
        .robots
        .iter()
        .filter_map(|r| {
            let p = r.pose.as_ref()?.pose.as_ref()?;
            Some(robot(r, p, frame_id, ts))
        })
        .collect();
    if let Some(ball) = &world.ball
        && ball.available
        && let Some(at) = &ball.position
    {
        let d = BALL_DIAMETER_M;
        entities.push(fg::SceneEntity {
            timestamp: Some(ts),
            frame_id: frame_id.to_string(),
            id: BALL_ENTITY.into(),
            spheres: vec![fg::SpherePrimitive {
                pose: Some(pose(at.x, at.y, d / 2.0, 0.0)),
                size: Some(fg::Vector3 { x: d, y: d, z: d }),
                color: color(1.0, 0.5, 0.0),
            }],
            ..Default::default()
        });
    }
    fg::SceneUpdate {
        deletions: vec![fg::SceneEntityDeletion {
            timestamp: Some(ts),
            r#type: fg::scene_entity_deletion::Type::All as i32,
            id: String::new(),
        }],
        entities,
    }
}

/// The pose of one estimate in its field's frame; None for an estimate without one.
pub(crate) fn pose_in_frame(estimate: &pb::Estimate, time_us: u64) -> Option<fg::PoseInFrame> {
    let p = estimate.pose.as_ref()?.pose.as_ref()?;
    Some(fg::PoseInFrame {
        timestamp: Some(timestamp(time_us)),
        frame_id: estimate.field_id.clone(),
        pose: Some(pose(p.x, p.y, 0.0, p.theta)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headings_become_rotations_about_the_vertical() {
        let q = pose(1.0, 2.0, 0.0, std::f64::consts::FRAC_PI_2)
            .orientation
            .unwrap();
        // Rotating +x by the quaternion gives +y.
        let (x, y) = (1.0 - 2.0 * q.z * q.z, 2.0 * q.w * q.z);
        assert!((x - 0.0).abs() < 1e-12 && (y - 1.0).abs() < 1e-12, "{q:?}");
        let t = timestamp(3_000_123);
        assert_eq!((t.seconds, t.nanos), (3, 123_000));
    }

    #[test]
    fn a_scene_replaces_everything_with_posed_robots_and_a_known_ball() {
        let robot = |id: &str, posed: bool| pb::RobotState {
            robot_id: id.into(),
            team: "blue".into(),
            pose: posed.then(|| pb::PoseEstimate {
                pose: Some(pb::Pose2 {
                    x: 0.5,
                    y: -1.0,
                    theta: 0.3,
                }),
                ..Default::default()
            }),
            ..Default::default()
        };
        let mut world = pb::World {
            field_id: "f".into(),
            robots: vec![robot("r1", true), robot("r2", false)],
            ball: Some(pb::BallEstimate {
                available: false,
                position: Some(pb::Vec2 { x: 1.0, y: 1.0 }),
                ..Default::default()
            }),
            ..Default::default()
        };
        let s = scene(&world, 10);
        assert_eq!(s.deletions.len(), 1);
        assert_eq!(
            s.deletions[0].r#type,
            fg::scene_entity_deletion::Type::All as i32
        );
        let ids: Vec<&str> = s.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["robot/r1"]);
        assert_eq!(s.entities[0].frame_id, "f");
        world.ball.as_mut().unwrap().available = true;
        let s = scene(&world, 10);
        let ball = s.entities.last().unwrap();
        assert_eq!(ball.id, BALL_ENTITY);
        let at = ball.spheres[0].pose.unwrap().position.unwrap();
        assert_eq!((at.x, at.y), (1.0, 1.0));
    }
}
