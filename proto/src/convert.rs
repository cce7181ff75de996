//! Field maps between `locus.v1` messages and `locus-field` types: the one place both
//! the server (CreateField, GetField) and the client (simulator, vision) convert them.
//! Presence and enum ranges are checked here, naming the message field; numbers are
//! checked by `FieldMap::validate`.

use crate::v1 as pb;
use locus_field::geometry::{Odometry, Pose2, Rect, Vec2};
use locus_field::map::{Color, FieldMap, Goal, Landmark, MapError, Wall};

pub fn vec2(v: Vec2) -> pb::Vec2 {
    pb::Vec2 { x: v.x, y: v.y }
}

fn arr2(v: [f64; 2]) -> pb::Vec2 {
    pb::Vec2 { x: v[0], y: v[1] }
}

/// An error naming a request field that is required but absent.
pub fn missing(field: &str) -> MapError {
    MapError {
        field: field.to_string(),
        reason: "is required".to_string(),
    }
}

/// A required `Vec2` field.
pub fn req_vec2(v: Option<pb::Vec2>, field: &str) -> Result<Vec2, MapError> {
    v.map(|v| Vec2::new(v.x, v.y)).ok_or_else(|| missing(field))
}

fn req_arr2(v: Option<pb::Vec2>, field: &str) -> Result<[f64; 2], MapError> {
    req_vec2(v, field).map(|v| [v.x, v.y])
}

/// The point a `Vec2` message holds (absent: the origin).
pub fn point(v: Option<pb::Vec2>) -> Vec2 {
    v.map(|v| Vec2::new(v.x, v.y)).unwrap_or_default()
}

pub fn rect(r: &Rect) -> pb::Rect {
    pb::Rect {
        x_min: r.x_min,
        x_max: r.x_max,
        y_min: r.y_min,
        y_max: r.y_max,
    }
}

fn req_rect(r: Option<pb::Rect>, field: &str) -> Result<Rect, MapError> {
    r.map(|r| Rect {
        x_min: r.x_min,
        x_max: r.x_max,
        y_min: r.y_min,
        y_max: r.y_max,
    })
    .ok_or_else(|| missing(field))
}

pub fn pose2(p: &Pose2) -> pb::Pose2 {
    pb::Pose2 {
        x: p.x,
        y: p.y,
        theta: p.theta,
    }
}

pub fn pose2_from_proto(p: &pb::Pose2) -> Pose2 {
    Pose2::new(p.x, p.y, p.theta)
}

pub fn odometry(o: &Odometry) -> pb::Odometry {
    pb::Odometry {
        dx: o.dx,
        dy: o.dy,
        dtheta: o.dtheta,
    }
}

pub fn odometry_from_proto(o: &pb::Odometry) -> Odometry {
    Odometry {
        dx: o.dx,
        dy: o.dy,
        dtheta: o.dtheta,
    }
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

/// An error naming an enum field that holds a value the API does not define.
pub fn unknown_enum(field: &str, v: i32) -> MapError {
    MapError {
        field: field.to_string(),
        reason: format!("unknown enum value {v}"),
    }
}

fn color_from_proto(v: i32, field: &str) -> Result<Color, MapError> {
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

/// A map as a message holds it; `FieldMap::validate` checks its numbers later. The
/// preset name is kept: the server ignores it on input, a client reads it back.
pub fn map_from_proto(m: pb::FieldMap) -> Result<FieldMap, MapError> {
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
        preset: (!m.preset.is_empty()).then_some(m.preset),
        carpet: req_rect(m.carpet, "map.carpet")?,
        field_lines: req_rect(m.field_lines, "map.field_lines")?,
        ball_radius: m.ball_radius,
        landmarks,
        goals,
        walls,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_field::presets;

    #[test]
    fn maps_round_trip_through_proto() {
        for name in presets::PRESET_NAMES {
            let map = presets::preset(name).unwrap();
            assert_eq!(map_from_proto(map_to_proto(&map)).unwrap(), map);
        }
    }

    #[test]
    fn missing_parts_and_bad_enums_are_named() {
        let mut m = map_to_proto(&presets::four_legged_2005());
        m.goals[1].left_post = None;
        let e = map_from_proto(m).unwrap_err();
        assert_eq!(e.field, "map.goals[1].left_post");
        let mut m = map_to_proto(&presets::four_legged_2005());
        m.walls.push(pb::Wall {
            color: 99,
            ..Default::default()
        });
        m.walls[0].start = Some(pb::Vec2::default());
        let e = map_from_proto(m).unwrap_err();
        assert_eq!(e.field, "map.walls[0].end");
    }
}
