//! The map of a field: carpet, field lines, beacons, goals and walls.
//!
//! Maps come from a preset (see `presets`) or from TOML/gRPC; `FieldMap::validate`
//! rejects anything a filter could not work with, so a stored map is always sane.

use crate::geometry::{Rect, Vec2};
use crate::ids::check_id;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use thiserror::Error;

/// Colours of landmarks, goals and walls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Color {
    #[default]
    Unspecified,
    SkyBlue,
    Yellow,
    Pink,
    Blue,
    White,
    Green,
    Orange,
}

/// A beacon: a vertical cylinder with two coloured bands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Landmark {
    pub id: String,
    /// Centre, field frame, m.
    pub position: [f64; 2],
    /// Cylinder radius, m.
    pub radius: f64,
    /// Height of the centre of the coloured part, m.
    pub height: f64,
    #[serde(default)]
    pub top_color: Color,
    #[serde(default)]
    pub bottom_color: Color,
}

impl Landmark {
    pub fn pos(&self) -> Vec2 {
        Vec2::new(self.position[0], self.position[1])
    }
}

/// A goal; `left_post` is on the left as seen from the field centre looking into it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    pub id: String,
    #[serde(default)]
    pub color: Color,
    pub left_post: [f64; 2],
    pub right_post: [f64; 2],
    #[serde(default)]
    pub depth: f64,
    #[serde(default)]
    pub height: f64,
}

impl Goal {
    pub fn left(&self) -> Vec2 {
        Vec2::new(self.left_post[0], self.left_post[1])
    }
    pub fn right(&self) -> Vec2 {
        Vec2::new(self.right_post[0], self.right_post[1])
    }
    pub fn centre(&self) -> Vec2 {
        0.5 * (self.left() + self.right())
    }
}

/// A wall segment of a walled field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    pub start: [f64; 2],
    pub end: [f64; 2],
    pub height: f64,
    #[serde(default)]
    pub color: Color,
}

impl Wall {
    pub fn start_point(&self) -> Vec2 {
        Vec2::new(self.start[0], self.start[1])
    }
    pub fn end_point(&self) -> Vec2 {
        Vec2::new(self.end[0], self.end[1])
    }
}

/// Everything known about the static field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldMap {
    /// The preset this map came from, if any.
    #[serde(default)]
    pub preset: Option<String>,
    /// The whole surface robots and the ball can be on.
    pub carpet: Rect,
    /// The playing area inside the field lines.
    pub field_lines: Rect,
    pub ball_radius: f64,
    #[serde(default)]
    pub landmarks: Vec<Landmark>,
    #[serde(default)]
    pub goals: Vec<Goal>,
    #[serde(default)]
    pub walls: Vec<Wall>,
}

/// Why a map was rejected; `field` names the offending map entry.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field}: {reason}")]
pub struct MapError {
    pub field: String,
    pub reason: String,
}

/// Largest coordinate magnitude a map may use, m.
pub const MAX_MAP_EXTENT: f64 = 1000.0;
/// Most landmarks, goals or walls a map may hold (each).
pub const MAX_MAP_ENTRIES: usize = 256;

fn err(field: impl Into<String>, reason: impl Into<String>) -> MapError {
    MapError {
        field: field.into(),
        reason: reason.into(),
    }
}

fn check_coord(field: &str, v: f64) -> Result<(), MapError> {
    if !v.is_finite() {
        return Err(err(field, format!("{v} is not a finite number")));
    }
    if v.abs() > MAX_MAP_EXTENT {
        return Err(err(
            field,
            format!("{v} is outside [-{MAX_MAP_EXTENT}, {MAX_MAP_EXTENT}]"),
        ));
    }
    Ok(())
}

fn check_point(field: &str, p: [f64; 2]) -> Result<(), MapError> {
    check_coord(&format!("{field}.x"), p[0])?;
    check_coord(&format!("{field}.y"), p[1])
}

fn check_positive(field: &str, v: f64, max: f64) -> Result<(), MapError> {
    if !v.is_finite() || v <= 0.0 || v > max {
        return Err(err(field, format!("{v} must be in (0, {max}]")));
    }
    Ok(())
}

fn check_non_negative(field: &str, v: f64, max: f64) -> Result<(), MapError> {
    if !v.is_finite() || !(0.0..=max).contains(&v) {
        return Err(err(field, format!("{v} must be in [0, {max}]")));
    }
    Ok(())
}

fn check_rect(field: &str, r: &Rect) -> Result<(), MapError> {
    check_coord(&format!("{field}.x_min"), r.x_min)?;
    check_coord(&format!("{field}.x_max"), r.x_max)?;
    check_coord(&format!("{field}.y_min"), r.y_min)?;
    check_coord(&format!("{field}.y_max"), r.y_max)?;
    if r.x_max <= r.x_min {
        return Err(err(field, "x_max must be greater than x_min"));
    }
    if r.y_max <= r.y_min {
        return Err(err(field, "y_max must be greater than y_min"));
    }
    Ok(())
}

/// Smallest carpet side accepted, m: a robot and a ball must fit on it.
pub const MIN_CARPET_SIDE_M: f64 = 0.5;

/// `p` (named `field`) lies on the carpet.
fn check_on_carpet(field: &str, p: [f64; 2], carpet: &Rect) -> Result<(), MapError> {
    if carpet.contains(Vec2::new(p[0], p[1])) {
        return Ok(());
    }
    Err(err(
        field,
        format!(
            "({}, {}) is off the carpet [{}, {}] × [{}, {}]",
            p[0], p[1], carpet.x_min, carpet.x_max, carpet.y_min, carpet.y_max
        ),
    ))
}

impl FieldMap {
    /// Checks every number and id; `Ok` means the filters can use the map as it is.
    pub fn validate(&self) -> Result<(), MapError> {
        check_rect("map.carpet", &self.carpet)?;
        if self.carpet.width() < MIN_CARPET_SIDE_M || self.carpet.height() < MIN_CARPET_SIDE_M {
            return Err(err(
                "map.carpet",
                format!(
                    "{} m × {} m is smaller than {MIN_CARPET_SIDE_M} m on a side",
                    self.carpet.width(),
                    self.carpet.height()
                ),
            ));
        }
        check_rect("map.field_lines", &self.field_lines)?;
        check_positive("map.ball_radius", self.ball_radius, 1.0)?;
        for (name, len) in [
            ("map.landmarks", self.landmarks.len()),
            ("map.goals", self.goals.len()),
            ("map.walls", self.walls.len()),
        ] {
            if len > MAX_MAP_ENTRIES {
                return Err(err(
                    name,
                    format!("{len} entries, more than {MAX_MAP_ENTRIES}"),
                ));
            }
        }
        let mut ids = HashSet::new();
        for (i, l) in self.landmarks.iter().enumerate() {
            let f = format!("map.landmarks[{i}]");
            check_id(&format!("{f}.id"), &l.id).map_err(|e| err(e.field, e.reason))?;
            if !ids.insert(l.id.as_str()) {
                return Err(err(format!("{f}.id"), format!("duplicate id '{}'", l.id)));
            }
            check_point(&format!("{f}.position"), l.position)?;
            check_on_carpet(&format!("{f}.position"), l.position, &self.carpet)?;
            check_positive(&format!("{f}.radius"), l.radius, 10.0)?;
            check_non_negative(&format!("{f}.height"), l.height, 100.0)?;
        }
        for (i, g) in self.goals.iter().enumerate() {
            let f = format!("map.goals[{i}]");
            check_id(&format!("{f}.id"), &g.id).map_err(|e| err(e.field, e.reason))?;
            if !ids.insert(g.id.as_str()) {
                return Err(err(format!("{f}.id"), format!("duplicate id '{}'", g.id)));
            }
            check_point(&format!("{f}.left_post"), g.left_post)?;
            check_point(&format!("{f}.right_post"), g.right_post)?;
            check_on_carpet(&format!("{f}.left_post"), g.left_post, &self.carpet)?;
            check_on_carpet(&format!("{f}.right_post"), g.right_post, &self.carpet)?;
            // Two goals sharing a post would make one post sighting fit either goal.
            for (j, other) in self.goals[..i].iter().enumerate() {
                for post in [g.left(), g.right()] {
                    if (post - other.left()).norm() < 1e-3 || (post - other.right()).norm() < 1e-3 {
                        return Err(err(f.clone(), format!("shares a post with map.goals[{j}]")));
                    }
                }
            }
            if (g.left() - g.right()).norm() < 1e-3 {
                return Err(err(
                    format!("{f}.right_post"),
                    "posts must be at least 1 mm apart",
                ));
            }
            check_non_negative(&format!("{f}.depth"), g.depth, 100.0)?;
            check_non_negative(&format!("{f}.height"), g.height, 100.0)?;
        }
        for (i, w) in self.walls.iter().enumerate() {
            let f = format!("map.walls[{i}]");
            check_point(&format!("{f}.start"), w.start)?;
            check_point(&format!("{f}.end"), w.end)?;
            if (w.start_point() - w.end_point()).norm() < 1e-3 {
                return Err(err(format!("{f}.end"), "wall must be at least 1 mm long"));
            }
            check_non_negative(&format!("{f}.height"), w.height, 100.0)?;
        }
        Ok(())
    }

    /// Index of the landmark with this id.
    pub fn landmark_index(&self, id: &str) -> Option<usize> {
        self.landmarks.iter().position(|l| l.id == id)
    }

    /// Index of the goal with this id.
    pub fn goal_index(&self, id: &str) -> Option<usize> {
        self.goals.iter().position(|g| g.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;

    #[test]
    fn presets_validate() {
        for name in presets::PRESET_NAMES {
            let map = presets::preset(name).expect("preset exists");
            map.validate().expect("preset is valid");
        }
    }

    #[test]
    fn validation_names_the_offending_entry() {
        let mut map = presets::four_legged_2005();
        map.landmarks[2].radius = f64::NAN;
        let e = map.validate().unwrap_err();
        assert_eq!(e.field, "map.landmarks[2].radius");

        let mut map = presets::four_legged_2005();
        map.goals[1].id = map.landmarks[0].id.clone();
        assert_eq!(map.validate().unwrap_err().field, "map.goals[1].id");

        let mut map = presets::four_legged_2005();
        map.carpet.x_max = map.carpet.x_min;
        assert_eq!(map.validate().unwrap_err().field, "map.carpet");
    }

    #[test]
    fn custom_map_parses_from_toml() {
        let text = r#"
            carpet = { x_min = -2.0, x_max = 2.0, y_min = -1.0, y_max = 1.0 }
            field_lines = { x_min = -1.8, x_max = 1.8, y_min = -0.9, y_max = 0.9 }
            ball_radius = 0.04
            [[landmarks]]
            id = "dock"
            position = [1.0, 0.5]
            radius = 0.1
            height = 0.4
            top_color = "orange"
        "#;
        let map: FieldMap = toml::from_str(text).expect("parses");
        map.validate().expect("valid");
        assert_eq!(map.landmarks[0].top_color, Color::Orange);
        assert_eq!(map.landmark_index("dock"), Some(0));
    }
}
