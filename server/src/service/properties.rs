//! Property tests (proptest) over the proto converters and the frame and map
//! validation: whatever the numbers and ids, no panic; every accepted map, frame and
//! answer holds only finite numbers; every rejection names a request field.

use crate::ball::fusion::BallFusionMode;
use crate::config::ServerConfig;
use crate::error::LocusError;
use crate::localizer::{LocalizerKind, RobotSetup};
use crate::service::convert::frame_from_proto;
use crate::session::FieldSession;
use crate::session::settings::SessionSettings;
use locus_field::presets::four_legged_2005;
use locus_proto::convert::map_from_proto;
use locus_proto::v1 as pb;
use proptest::prelude::*;
use std::sync::Arc;

/// Numbers as an attacker would pick them: specials, edges, and plain values.
fn number() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-0.0),
        Just(5e-324),
        Just(f64::MAX),
        Just(1e17),
        -4.0..4.0f64,
        -60.0..60.0f64,
        any::<f64>(),
    ]
}

fn id() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("yellow-pink".to_string()),
        Just("sky-blue-goal".to_string()),
        Just("yellow-goal".to_string()),
        Just(String::new()),
        "[a-z-]{1,12}",
        ".{0,80}",
    ]
}

fn vec2() -> impl Strategy<Value = Option<pb::Vec2>> {
    prop::option::of((number(), number()).prop_map(|(x, y)| pb::Vec2 { x, y }))
}

fn frame() -> impl Strategy<Value = pb::Frame> {
    let flag = (id(), number(), number(), prop::option::of(number())).prop_map(
        |(landmark_id, left_bearing, right_bearing, distance)| pb::FlagPercept {
            landmark_id,
            left_bearing,
            right_bearing,
            distance,
        },
    );
    let goal = (id(), prop::option::of(number()), prop::option::of(number())).prop_map(
        |(goal_id, left_post_bearing, right_post_bearing)| pb::GoalPercept {
            goal_id,
            left_post_bearing,
            right_post_bearing,
        },
    );
    let line = (vec2(), vec2()).prop_map(|(start, end)| pb::LineSegment { start, end });
    let ball = prop::option::of((number(), number(), any::<bool>()).prop_map(
        |(bearing, distance, distance_from_width)| pb::BallPercept {
            bearing,
            distance,
            distance_from_width,
        },
    ));
    let odometry = prop::option::of(
        (number(), number(), number()).prop_map(|(dx, dy, dtheta)| pb::Odometry { dx, dy, dtheta }),
    );
    (
        any::<u64>(),
        any::<u64>(),
        odometry,
        ball,
        prop::collection::vec(flag, 0..4),
        prop::collection::vec(goal, 0..3),
        prop::collection::vec(line, 0..3),
    )
        .prop_map(
            |(sequence, capture_time_us, odometry, ball, flags, goals, border_lines)| pb::Frame {
                field_id: "f".into(),
                robot_id: "r".into(),
                sequence,
                capture_time_us,
                odometry,
                ball,
                flags,
                goals,
                border_lines,
                ..Default::default()
            },
        )
}

fn map() -> impl Strategy<Value = pb::FieldMap> {
    let rect = || {
        prop::option::of((number(), number(), number(), number()).prop_map(
            |(x_min, x_max, y_min, y_max)| pb::Rect {
                x_min,
                x_max,
                y_min,
                y_max,
            },
        ))
    };
    let base = map_proto_of_preset();
    (rect(), rect(), number(), number(), vec2(), 0..4usize).prop_map(
        move |(carpet, field_lines, ball_radius, radius, position, which)| {
            let mut m = base.clone();
            match which {
                0 => m.carpet = carpet,
                1 => m.field_lines = field_lines,
                2 => m.ball_radius = ball_radius,
                _ => {
                    m.landmarks[0].radius = radius;
                    m.landmarks[0].position = position;
                }
            }
            m
        },
    )
}

fn map_proto_of_preset() -> pb::FieldMap {
    locus_proto::convert::map_to_proto(&four_legged_2005())
}

/// No NaN or infinity anywhere in a value's Debug form.
fn all_finite(debug: &str) -> bool {
    !(debug.contains("NaN") || debug.contains("inf"))
}

/// The request field an error names (the text before its first ':').
fn names_a_field(e: &LocusError) -> bool {
    let text = e.to_string();
    text.split_once(':')
        .is_some_and(|(field, _)| !field.is_empty() && !field.contains(' '))
}

fn session() -> FieldSession {
    let config = ServerConfig::default();
    FieldSession::new(
        Arc::new(four_legged_2005()),
        BallFusionMode::PerceptRelations,
        SessionSettings::for_field(&config, "f"),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn frames_never_panic_and_answers_stay_finite(frames in prop::collection::vec(frame(), 1..6)) {
        let mut s = session();
        s.register("r", "", RobotSetup::new(LocalizerKind::Mcl, None)).unwrap();
        for (i, f) in frames.iter().enumerate() {
            let result = frame_from_proto(f)
                .and_then(|input| s.apply_frame("r", &input, 1_000_000 + i as u64));
            match result {
                Ok(outcome) => prop_assert!(all_finite(&format!("{outcome:?}")), "{outcome:?}"),
                Err(e) => prop_assert!(names_a_field(&e), "{e}"),
            }
        }
        let world = format!("{:?}", s.world(10));
        prop_assert!(all_finite(&world), "{}", world);
    }

    #[test]
    fn maps_never_panic_and_accepted_maps_are_finite(m in map()) {
        match map_from_proto(m).map_err(LocusError::from).and_then(|map| {
            map.validate()?;
            Ok(map)
        }) {
            Ok(map) => prop_assert!(all_finite(&format!("{map:?}")), "{map:?}"),
            Err(e) => prop_assert!(names_a_field(&e) && e.to_string().starts_with("map."), "{e}"),
        }
    }
}
