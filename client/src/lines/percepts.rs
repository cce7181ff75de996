//! An extraction as frame percepts: segments and the goal sighting, the goal named by
//! its colour in the field map.

use super::extract::Extraction;
use super::image::Class;
use crate::proto;

/// The border lines and goal sighting of one image for a `Frame`.
pub fn frame_percepts(
    e: &Extraction,
    map: &proto::FieldMap,
) -> (Vec<proto::LineSegment>, Option<proto::GoalSighting>) {
    let lines = e
        .segments
        .iter()
        .map(|s| proto::LineSegment {
            start: Some(proto::Vec2 {
                x: s.start.0,
                y: s.start.1,
            }),
            end: Some(proto::Vec2 {
                x: s.end.0,
                y: s.end.1,
            }),
        })
        .collect();
    let goal = e.goal.and_then(|g| {
        let wanted = match g.class {
            Class::Blue => [proto::Color::Blue, proto::Color::SkyBlue],
            Class::Yellow => [proto::Color::Yellow, proto::Color::Yellow],
            _ => return None,
        };
        map.goals
            .iter()
            .find(|goal| wanted.iter().any(|c| *c as i32 == goal.color))
            .map(|goal| proto::GoalSighting {
                goal_id: goal.id.clone(),
                bearing: g.bearing,
            })
    });
    (lines, goal)
}
