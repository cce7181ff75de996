//! Built-in field maps: the Sony Four-Legged League 2005 field (rUNSWift's numbers) and
//! the walled middle-size field of the border-line paper (docs/architecture.md).

use crate::geometry::Rect;
use crate::map::{Color, FieldMap, Goal, Landmark, Wall};

/// Name of the Sony Four-Legged League 2005 field (rUNSWift numbers).
pub const FOUR_LEGGED_2005: &str = "four-legged-2005";
/// Name of the walled middle-size field of the border-line paper.
pub const MIDDLE_SIZE_2001: &str = "middle-size-2001";
/// Every preset name, in the order `--help` and errors list them.
pub const PRESET_NAMES: [&str; 2] = [FOUR_LEGGED_2005, MIDDLE_SIZE_2001];

/// The preset with this name.
pub fn preset(name: &str) -> Option<FieldMap> {
    match name {
        FOUR_LEGGED_2005 => Some(four_legged_2005()),
        MIDDLE_SIZE_2001 => Some(middle_size_2001()),
        _ => None,
    }
}

/// The preset with this name, or a message that lists the known ones.
pub fn lookup(name: &str) -> Result<FieldMap, String> {
    preset(name).ok_or_else(|| {
        format!(
            "unknown preset '{}' (known: {})",
            crate::ids::clip(name),
            PRESET_NAMES.join(", ")
        )
    })
}

fn beacon(id: &str, x: f64, y: f64, top: Color, bottom: Color) -> Landmark {
    Landmark {
        id: id.to_string(),
        position: [x, y],
        radius: 0.05,
        height: 0.3,
        top_color: top,
        bottom_color: bottom,
    }
}

/// 5.4 × 3.6 m field lines on a 6 × 4 m carpet, no walls, four beacons, two goals.
pub fn four_legged_2005() -> FieldMap {
    use Color::{Pink, SkyBlue, Yellow};
    FieldMap {
        preset: Some(FOUR_LEGGED_2005.to_string()),
        carpet: Rect {
            x_min: -3.0,
            x_max: 3.0,
            y_min: -2.0,
            y_max: 2.0,
        },
        field_lines: Rect {
            x_min: -2.7,
            x_max: 2.7,
            y_min: -1.8,
            y_max: 1.8,
        },
        ball_radius: 0.042,
        landmarks: vec![
            beacon("sky-blue-over-pink", 1.35, 1.95, SkyBlue, Pink),
            beacon("yellow-over-pink", -1.35, 1.95, Yellow, Pink),
            beacon("pink-over-sky-blue", 1.35, -1.95, Pink, SkyBlue),
            beacon("pink-over-yellow", -1.35, -1.95, Pink, Yellow),
        ],
        goals: vec![
            Goal {
                id: "sky-blue-goal".to_string(),
                color: SkyBlue,
                left_post: [2.7, 0.4],
                right_post: [2.7, -0.4],
                depth: 0.3,
                height: 0.3,
            },
            Goal {
                id: "yellow-goal".to_string(),
                color: Yellow,
                left_post: [-2.7, -0.4],
                right_post: [-2.7, 0.4],
                depth: 0.3,
                height: 0.3,
            },
        ],
        walls: vec![],
    }
}

/// 9 × 5 m inside white walls 0.5 m high, 2 m goals set into the end walls.
pub fn middle_size_2001() -> FieldMap {
    FieldMap {
        preset: Some(MIDDLE_SIZE_2001.to_string()),
        ..walled(4.5, 2.5, Some(1.0))
    }
}

/// A rectangular walled field of any size with the layout of `middle-size-2001`
/// (half sizes `x_max` × `y_max`): white walls 0.5 m high; with `goal_half`, a goal
/// mouth of that half width in each end wall (blue at +x, yellow at −x, 0.5 m deep,
/// 1 m high) and the end wall split in two beside it. For rendering and extraction
/// experiments on walled fields other than the preset.
pub fn walled(x_max: f64, y_max: f64, goal_half: Option<f64>) -> FieldMap {
    let wall = |start: [f64; 2], end: [f64; 2]| Wall {
        start,
        end,
        height: 0.5,
        color: Color::White,
    };
    let area = Rect {
        x_min: -x_max,
        x_max,
        y_min: -y_max,
        y_max,
    };
    // Side walls, counter-clockwise from the right-hand (−y) side.
    let mut walls = vec![
        wall([-x_max, -y_max], [x_max, -y_max]),
        wall([x_max, y_max], [-x_max, y_max]),
    ];
    let mut goals = Vec::new();
    match goal_half {
        Some(g) => {
            // End walls beside the blue goal (+x) and beside the yellow goal (−x).
            walls.extend([
                wall([x_max, -y_max], [x_max, -g]),
                wall([x_max, g], [x_max, y_max]),
                wall([-x_max, y_max], [-x_max, g]),
                wall([-x_max, -g], [-x_max, -y_max]),
            ]);
            let goal = |id: &str, color: Color, x: f64, left_y: f64| Goal {
                id: id.to_string(),
                color,
                left_post: [x, left_y],
                right_post: [x, -left_y],
                depth: 0.5,
                height: 1.0,
            };
            goals.push(goal("blue-goal", Color::Blue, x_max, g));
            goals.push(goal("yellow-goal", Color::Yellow, -x_max, -g));
        }
        None => walls.extend([
            wall([x_max, -y_max], [x_max, y_max]),
            wall([-x_max, y_max], [-x_max, -y_max]),
        ]),
    }
    FieldMap {
        preset: None,
        carpet: area,
        field_lines: area,
        ball_radius: 0.11,
        landmarks: vec![],
        goals,
        walls,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_legged_matches_design_numbers() {
        let m = four_legged_2005();
        assert_eq!(m.landmarks.len(), 4);
        assert_eq!(m.goals.len(), 2);
        assert!((m.carpet.width() - 6.0).abs() < 1e-12);
        assert!((m.field_lines.height() - 3.6).abs() < 1e-12);
        let sky = &m.goals[0];
        assert!(((sky.left() - sky.right()).norm() - 0.8).abs() < 1e-12);
        assert!(sky.left().y > 0.0 && sky.centre().x > 0.0);
        // Seen from the field centre the left post of each goal has the larger bearing.
        let centre = crate::geometry::Pose2::new(0.0, 0.0, std::f64::consts::PI);
        let yellow = &m.goals[1];
        assert!(centre.bearing_to(yellow.left()) > centre.bearing_to(yellow.right()));
    }

    #[test]
    fn middle_size_walls_enclose_the_carpet() {
        let m = middle_size_2001();
        let wall_length: f64 = m
            .walls
            .iter()
            .map(|w| (w.end_point() - w.start_point()).norm())
            .sum();
        // Perimeter 2·(9 + 5) less the two 2 m goal mouths.
        assert!((wall_length - (28.0 - 4.0)).abs() < 1e-9);
        assert!(preset("nope").is_none());
    }
}
