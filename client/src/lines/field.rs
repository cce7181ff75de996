//! A rectangular walled field as a map, for rendering and extraction without a server
//! (benchmarks, tests, `--camera` experiments): the layout of the `middle-size-2001`
//! preset, with any size.

use crate::proto;

fn wall(a: (f64, f64), b: (f64, f64)) -> proto::Wall {
    proto::Wall {
        start: Some(proto::Vec2 { x: a.0, y: a.1 }),
        end: Some(proto::Vec2 { x: b.0, y: b.1 }),
        height: 0.5,
        color: proto::Color::White as i32,
    }
}

/// White walls 0.5 m high around `x_max` × `y_max` (half sizes), in the preset's order:
/// the −y and +y side walls, then the +x and −x end walls. With `goal_half`, each end
/// wall has a goal mouth of that half width (blue at +x, yellow at −x, 0.5 m deep,
/// 1 m high) and is split in two pieces beside it.
pub fn walled_field(x_max: f64, y_max: f64, goal_half: Option<f64>) -> proto::FieldMap {
    let mut walls = vec![
        wall((-x_max, -y_max), (x_max, -y_max)),
        wall((x_max, y_max), (-x_max, y_max)),
    ];
    let mut goals = Vec::new();
    match goal_half {
        Some(g) => {
            walls.extend([
                wall((x_max, -y_max), (x_max, -g)),
                wall((x_max, g), (x_max, y_max)),
                wall((-x_max, y_max), (-x_max, g)),
                wall((-x_max, -g), (-x_max, -y_max)),
            ]);
            let goal = |id: &str, color: proto::Color, x: f64, left_y: f64| proto::Goal {
                id: id.into(),
                color: color as i32,
                left_post: Some(proto::Vec2 { x, y: left_y }),
                right_post: Some(proto::Vec2 { x, y: -left_y }),
                depth: 0.5,
                height: 1.0,
            };
            goals.push(goal("blue-goal", proto::Color::Blue, x_max, g));
            goals.push(goal("yellow-goal", proto::Color::Yellow, -x_max, -g));
        }
        None => walls.extend([
            wall((x_max, -y_max), (x_max, y_max)),
            wall((-x_max, y_max), (-x_max, -y_max)),
        ]),
    }
    proto::FieldMap {
        carpet: Some(proto::Rect {
            x_min: -x_max,
            x_max,
            y_min: -y_max,
            y_max,
        }),
        ball_radius: 0.11,
        goals,
        walls,
        ..Default::default()
    }
}
