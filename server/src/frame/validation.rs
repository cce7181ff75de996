//! Validation of incoming frames: nothing non-finite, out of range or unknown gets past
//! here, so no filter ever sees a NaN. Errors name the offending field.

use crate::frame::{FlagPercept, Frame, FrameInput, GoalPercept, GoalSighting};
use locus_field::map::FieldMap;
use locus_field::observation::distance_from_width;
use std::f64::consts::PI;
use thiserror::Error;

/// Largest percept distance or coordinate accepted, m.
pub const MAX_PERCEPT_DISTANCE: f64 = 50.0;
/// Largest translation per frame in odometry, m.
pub const MAX_ODOMETRY_STEP: f64 = 2.0;

/// Why a frame was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FrameError {
    #[error("{field}: {value} is not a finite number")]
    NotFinite { field: String, value: f64 },
    #[error("{field}: {value} is outside [{min}, {max}]")]
    OutOfRange {
        field: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{field}: unknown {kind} '{}' on this field", locus_field::ids::clip(.id))]
    UnknownId {
        field: String,
        kind: &'static str,
        id: String,
    },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// The frame comes before the robot's last accepted one (sequence or capture time).
    #[error("{field}: {reason}")]
    OutOfOrder { field: String, reason: String },
    #[error("frame: {count} percepts, more than the limit of {limit}")]
    TooManyPercepts { count: usize, limit: usize },
}

impl FrameError {
    /// The request field this error is about.
    #[cfg(test)]
    pub fn field(&self) -> &str {
        match self {
            FrameError::NotFinite { field, .. }
            | FrameError::OutOfRange { field, .. }
            | FrameError::UnknownId { field, .. }
            | FrameError::Invalid { field, .. }
            | FrameError::OutOfOrder { field, .. } => field,
            FrameError::TooManyPercepts { .. } => "frame",
        }
    }
}

fn check(field: impl Fn() -> String, value: f64, min: f64, max: f64) -> Result<f64, FrameError> {
    if !value.is_finite() {
        return Err(FrameError::NotFinite {
            field: field(),
            value,
        });
    }
    if value < min || value > max {
        return Err(FrameError::OutOfRange {
            field: field(),
            value,
            min,
            max,
        });
    }
    Ok(value)
}

/// The angle from `right` counter-clockwise to `left`, which must be in (0, π): the
/// left edge (or post) of an object has the larger bearing.
fn left_of_right(field: String, what: &str, left: f64, right: f64) -> Result<f64, FrameError> {
    let width = locus_field::geometry::normalize_angle(left - right);
    if width <= 0.0 || width >= PI {
        return Err(FrameError::Invalid {
            field,
            reason: format!(
                "left {what} ({left}) must be counter-clockwise of the right {what} ({right}) by less than π"
            ),
        });
    }
    Ok(width)
}

fn bearing(field: impl Fn() -> String, value: f64) -> Result<f64, FrameError> {
    check(field, value, -PI, PI)
}

fn distance(field: impl Fn() -> String, value: f64) -> Result<f64, FrameError> {
    let v = check(&field, value, 0.0, MAX_PERCEPT_DISTANCE)?;
    if v == 0.0 {
        return Err(FrameError::Invalid {
            field: field(),
            reason: "distance must be greater than 0".to_string(),
        });
    }
    Ok(v)
}

/// Checks a frame against the map and the per-frame percept limit.
/// Where a robot's frames stand: the sequence, capture time and boot id of its last
/// accepted frame (`None` before its first, and after a reset).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct FrameOrder {
    pub last_sequence: Option<u64>,
    pub last_capture_time_us: Option<u64>,
    pub last_boot_id: u64,
    /// The frames refused in a row as out of order since the last accepted one.
    pub stale: StaleRun,
}

/// Frames refused in a row as out of order (behind the last accepted one), and the
/// last of them. Not stored: a restart forgets it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct StaleRun {
    pub count: u32,
    pub sequence: u64,
    pub capture_time_us: u64,
}

impl StaleRun {
    /// Whether `input` comes after the run's last frame as the next frame of a robot
    /// may: later in sequence and time, within the steps any frame is held to (so the
    /// frame that ends a run cannot jump further than an in-order one could).
    fn continued_by(&self, input: &FrameInput) -> bool {
        input.sequence > self.sequence
            && input.sequence - self.sequence <= MAX_SEQUENCE_STEP
            && input.capture_time_us >= self.capture_time_us
            && input.capture_time_us - self.capture_time_us <= MAX_CAPTURE_STEP_US
    }
}

/// Out-of-order frames in a row, each after the one before it, after which ordering
/// restarts at the last of them: frames that are in order among themselves but all
/// behind the last accepted one mean that one was far ahead of the robot's own (a
/// sequence or clock value within the allowed step, but wrong), and a single frame
/// must not lock the robot out. The price: three or more old frames sent again in
/// order (a replayed outbox, a second stream of the same robot still draining) rewind
/// the ordering, and their odometry is applied again.
pub const STALE_RUN_TO_RESTART: u32 = 3;

/// Largest step of the sequence from one frame to the next.
pub const MAX_SEQUENCE_STEP: u64 = 1_000_000;
/// Largest step ahead of the capture time from one frame to the next, µs (1 h).
pub const MAX_CAPTURE_STEP_US: u64 = 3_600_000_000;
/// A capture time further back than this is a reset of the robot's clock, µs (60 s).
pub const CLOCK_RESET_US: u64 = 60_000_000;

/// How a frame continues the robot's frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Continuity {
    /// The robot's first frame, or the next one in order.
    InOrder,
    /// A new boot id, sequence 1 again after later ones, or a sequence more than
    /// `MAX_SEQUENCE_STEP` behind the last (a counter that restarted, or a last frame
    /// whose sequence was far off): ordering restarts here.
    Reboot,
    /// The capture time jumped back by more than `CLOCK_RESET_US`.
    ClockReset,
    /// The `STALE_RUN_TO_RESTART`-th frame in a row behind the last accepted one, each
    /// after the one before: that last one was far ahead, ordering restarts here.
    Overtaken,
}

impl FrameOrder {
    /// How `input` continues these frames, or why it cannot (the rules of the proto's
    /// `Frame.sequence`, `capture_time_us` and `boot_id`).
    fn continuity(&self, input: &FrameInput) -> Result<Continuity, FrameError> {
        let (Some(last_seq), Some(last_time)) = (self.last_sequence, self.last_capture_time_us)
        else {
            return Ok(Continuity::InOrder);
        };
        let new_boot = input.boot_id != 0 && input.boot_id != self.last_boot_id;
        // Far behind is a restarted counter, as far back in time is a reset clock: a
        // reference far ahead (one frame with sequence 2⁶⁴ − 1, after a reboot or as a
        // robot's first frame) must not refuse the robot's own frames until it reboots.
        let restarted = last_seq.saturating_sub(input.sequence) > MAX_SEQUENCE_STEP;
        if new_boot || (input.sequence == 1 && last_seq > 1) || restarted {
            return Ok(Continuity::Reboot);
        }
        let invalid = |field: &str, reason: String| FrameError::Invalid {
            field: field.into(),
            reason,
        };
        let t = input.capture_time_us;
        let behind =
            input.sequence <= last_seq || (t < last_time && last_time - t <= CLOCK_RESET_US);
        if behind && self.ends_a_stale_run(input) {
            return Ok(Continuity::Overtaken);
        }
        let out_of_order = |field: &str, reason: String| FrameError::OutOfOrder {
            field: field.into(),
            reason,
        };
        if input.sequence <= last_seq {
            return Err(out_of_order(
                "sequence",
                format!(
                    "{} is not after the robot's last sequence {last_seq}",
                    input.sequence
                ),
            ));
        }
        if input.sequence - last_seq > MAX_SEQUENCE_STEP {
            return Err(invalid(
                "sequence",
                format!(
                    "{} is more than {MAX_SEQUENCE_STEP} after the robot's last sequence {last_seq}",
                    input.sequence
                ),
            ));
        }
        if t < last_time {
            if last_time - t > CLOCK_RESET_US {
                return Ok(Continuity::ClockReset);
            }
            return Err(out_of_order(
                "capture_time_us",
                format!("{t} is before the robot's previous frame ({last_time})"),
            ));
        }
        if t - last_time > MAX_CAPTURE_STEP_US {
            return Err(invalid(
                "capture_time_us",
                format!(
                    "{t} is more than {} s after the robot's previous frame ({last_time})",
                    MAX_CAPTURE_STEP_US / 1_000_000
                ),
            ));
        }
        Ok(Continuity::InOrder)
    }

    /// Whether `input` would be the `STALE_RUN_TO_RESTART`-th out-of-order frame in a
    /// row, each after the one before it.
    fn ends_a_stale_run(&self, input: &FrameInput) -> bool {
        self.stale.count + 1 >= STALE_RUN_TO_RESTART && self.stale.continued_by(input)
    }

    /// Notes a refused frame: one refused as out of order continues the run of such
    /// frames (or starts one); one refused for its own values ends any run, as the
    /// frames are no longer out of order in a row.
    pub fn note_refusal(&mut self, input: &FrameInput, error: &FrameError) {
        if error.is_out_of_order() {
            self.refused_as_stale(input);
        } else {
            self.stale = StaleRun::default();
        }
    }

    /// Notes a frame refused as out of order: it continues the run of such frames if
    /// it comes after the run's last, or starts a new run.
    fn refused_as_stale(&mut self, input: &FrameInput) {
        let run = self.stale;
        let continues = run.count > 0 && run.continued_by(input);
        self.stale = StaleRun {
            count: if continues { run.count + 1 } else { 1 },
            sequence: input.sequence,
            capture_time_us: input.capture_time_us,
        };
    }
}

impl FrameError {
    /// Whether the frame was refused for coming before the robot's last accepted one
    /// (its sequence or capture time), as opposed to a bad value of its own.
    pub fn is_out_of_order(&self) -> bool {
        matches!(self, FrameError::OutOfOrder { .. })
    }
}

/// The one entry point for an incoming frame: its order against the robot's last
/// frame, its size, every number and every id. `Ok` is a frame every filter can use,
/// with how it continues the robot's frames.
pub(crate) fn validate_frame(
    input: &FrameInput,
    order: FrameOrder,
    map: &FieldMap,
    max_percepts: usize,
    receive_time_us: u64,
) -> Result<(Frame, Continuity), FrameError> {
    // The frame's own values are checked first, so that only a frame that is fine but
    // for its order counts as out of order (see `StaleRun`).
    let continuity = order.continuity(input);
    let count = input.flags.len()
        + input.goals.len()
        + input.border_lines.len()
        + usize::from(input.ball.is_some())
        + usize::from(input.goal_sighting.is_some());
    if count > max_percepts {
        return Err(FrameError::TooManyPercepts {
            count,
            limit: max_percepts,
        });
    }

    let o = &input.odometry;
    let step = MAX_ODOMETRY_STEP;
    check(|| "odometry.dx".into(), o.dx, -step, step)?;
    check(|| "odometry.dy".into(), o.dy, -step, step)?;
    check(|| "odometry.dtheta".into(), o.dtheta, -PI, PI)?;

    let ball = match input.ball {
        Some(b) => {
            bearing(|| "ball.bearing".into(), b.bearing)?;
            distance(|| "ball.distance".into(), b.distance)?;
            Some(b)
        }
        None => None,
    };

    let mut flags = Vec::with_capacity(input.flags.len());
    for (i, f) in input.flags.iter().enumerate() {
        let landmark = map
            .landmark_index(&f.landmark_id)
            .ok_or_else(|| FrameError::UnknownId {
                field: format!("flags[{i}].landmark_id"),
                kind: "landmark",
                id: f.landmark_id.clone(),
            })?;
        let left = bearing(|| format!("flags[{i}].left_bearing"), f.left_bearing)?;
        let right = bearing(|| format!("flags[{i}].right_bearing"), f.right_bearing)?;
        // Edges may straddle ±π, so compare through the wrapped width.
        let width = left_of_right(format!("flags[{i}].left_bearing"), "edge", left, right)?;
        let d = match f.distance {
            Some(d) => distance(|| format!("flags[{i}].distance"), d)?,
            None => {
                let d = distance_from_width(map.landmarks[landmark].radius, width);
                if d > MAX_PERCEPT_DISTANCE {
                    return Err(FrameError::Invalid {
                        field: format!("flags[{i}].left_bearing"),
                        reason: format!(
                            "angular width {width} rad implies {d:.1} m, more than {MAX_PERCEPT_DISTANCE} m"
                        ),
                    });
                }
                d
            }
        };
        flags.push(FlagPercept {
            landmark,
            left_bearing: left,
            right_bearing: right,
            distance: d,
            width_derived: f.distance.is_none(),
        });
    }

    let mut goals = Vec::with_capacity(input.goals.len());
    for (i, g) in input.goals.iter().enumerate() {
        let goal = map
            .goal_index(&g.goal_id)
            .ok_or_else(|| FrameError::UnknownId {
                field: format!("goals[{i}].goal_id"),
                kind: "goal",
                id: g.goal_id.clone(),
            })?;
        if g.left_post_bearing.is_none() && g.right_post_bearing.is_none() {
            return Err(FrameError::Invalid {
                field: format!("goals[{i}]"),
                reason: "at least one of left_post_bearing and right_post_bearing is required"
                    .to_string(),
            });
        }
        let left = g
            .left_post_bearing
            .map(|b| bearing(|| format!("goals[{i}].left_post_bearing"), b))
            .transpose()?;
        let right = g
            .right_post_bearing
            .map(|b| bearing(|| format!("goals[{i}].right_post_bearing"), b))
            .transpose()?;
        if let (Some(l), Some(r)) = (left, right) {
            left_of_right(format!("goals[{i}].left_post_bearing"), "post", l, r)?;
        }
        goals.push(GoalPercept {
            goal,
            left_post_bearing: left,
            right_post_bearing: right,
        });
    }

    let lim = MAX_PERCEPT_DISTANCE;
    for (i, s) in input.border_lines.iter().enumerate() {
        check(
            || format!("border_lines[{i}].start.x"),
            s.start.x,
            -lim,
            lim,
        )?;
        check(
            || format!("border_lines[{i}].start.y"),
            s.start.y,
            -lim,
            lim,
        )?;
        check(|| format!("border_lines[{i}].end.x"), s.end.x, -lim, lim)?;
        check(|| format!("border_lines[{i}].end.y"), s.end.y, -lim, lim)?;
        if (s.end - s.start).norm() < 1e-3 {
            return Err(FrameError::Invalid {
                field: format!("border_lines[{i}]"),
                reason: "segment must be at least 1 mm long".to_string(),
            });
        }
    }

    let goal_sighting = match &input.goal_sighting {
        Some(s) => {
            let goal = map
                .goal_index(&s.goal_id)
                .ok_or_else(|| FrameError::UnknownId {
                    field: "goal_sighting.goal_id".to_string(),
                    kind: "goal",
                    id: s.goal_id.clone(),
                })?;
            let b = bearing(|| "goal_sighting.bearing".into(), s.bearing)?;
            Some(GoalSighting { goal, bearing: b })
        }
        None => None,
    };

    let frame = Frame {
        sequence: input.sequence,
        capture_time_us: input.capture_time_us,
        receive_time_us,
        odometry: input.odometry,
        ball,
        flags,
        goals,
        border_lines: input.border_lines.clone(),
        goal_sighting,
    };
    Ok((frame, continuity?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{BallPercept, FlagPerceptInput, GoalPerceptInput};
    use locus_field::presets::four_legged_2005;

    fn frame() -> FrameInput {
        FrameInput {
            sequence: 1,
            ball: Some(BallPercept {
                bearing: 0.1,
                distance: 1.0,
                width_derived: false,
            }),
            flags: vec![FlagPerceptInput {
                landmark_id: "yellow-over-pink".into(),
                left_bearing: 0.3,
                right_bearing: 0.25,
                distance: None,
            }],
            goals: vec![GoalPerceptInput {
                goal_id: "sky-blue-goal".into(),
                left_post_bearing: Some(-0.1),
                right_post_bearing: Some(-0.4),
            }],
            ..Default::default()
        }
    }

    #[test]
    fn valid_frame_resolves_ids_and_derives_flag_distance() {
        let map = four_legged_2005();
        let (f, _) = validate_frame(&frame(), FrameOrder::default(), &map, 16, 0).expect("valid");
        assert_eq!(f.flags[0].landmark, 1);
        let expected = 0.05 / (0.025f64).sin();
        assert!((f.flags[0].distance - expected).abs() < 1e-12);
        assert!((f.flags[0].bearing() - 0.275).abs() < 1e-12);
        assert_eq!(f.goals[0].goal, 0);
    }

    #[test]
    fn each_bad_value_names_its_field() {
        let map = four_legged_2005();
        type Mutation = Box<dyn Fn(&mut FrameInput)>;
        let cases: Vec<(Mutation, &str)> = vec![
            (Box::new(|f| f.odometry.dx = f64::NAN), "odometry.dx"),
            (Box::new(|f| f.odometry.dtheta = 4.0), "odometry.dtheta"),
            (
                Box::new(|f| f.ball.as_mut().unwrap().distance = f64::INFINITY),
                "ball.distance",
            ),
            (
                Box::new(|f| f.ball.as_mut().unwrap().distance = 0.0),
                "ball.distance",
            ),
            (
                Box::new(|f| f.flags[0].landmark_id = "nope".into()),
                "flags[0].landmark_id",
            ),
            (
                Box::new(|f| f.flags[0].right_bearing = 0.5),
                "flags[0].left_bearing",
            ),
            (
                Box::new(|f| f.goals[0].goal_id = "x".into()),
                "goals[0].goal_id",
            ),
            (
                Box::new(|f| {
                    f.goals[0].left_post_bearing = None;
                    f.goals[0].right_post_bearing = None;
                }),
                "goals[0]",
            ),
            (
                Box::new(|f| f.goals[0].right_post_bearing = Some(-7.0)),
                "goals[0].right_post_bearing",
            ),
        ];
        for (mutate, field) in cases {
            let mut f = frame();
            mutate(&mut f);
            let e = validate_frame(&f, FrameOrder::default(), &map, 16, 0).unwrap_err();
            assert_eq!(e.field(), field, "{e}");
        }
    }

    #[test]
    fn too_many_percepts_is_rejected() {
        let map = four_legged_2005();
        let mut f = frame();
        f.flags = vec![f.flags[0].clone(); 20];
        let e = validate_frame(&f, FrameOrder::default(), &map, 16, 0).unwrap_err();
        assert!(matches!(
            e,
            FrameError::TooManyPercepts {
                count: 22,
                limit: 16
            }
        ));
    }

    #[test]
    fn frame_order_rules_refuse_without_locking_out() {
        let map = four_legged_2005();
        let order = FrameOrder {
            last_sequence: Some(7),
            last_capture_time_us: Some(100_000_000),
            last_boot_id: 42,
            stale: StaleRun::default(),
        };
        let check = |sequence: u64, capture_time_us: u64, boot_id: u64| {
            let mut f = frame();
            (f.sequence, f.capture_time_us, f.boot_id) = (sequence, capture_time_us, boot_id);
            validate_frame(&f, order, &map, 16, 0).map(|(_, c)| c)
        };
        assert_eq!(check(8, 100_000_000, 42), Ok(Continuity::InOrder));
        assert_eq!(check(8, 100_000_000, 0), Ok(Continuity::InOrder));
        let e = check(7, 100_000_001, 42).unwrap_err();
        assert_eq!(
            e.to_string(),
            "sequence: 7 is not after the robot's last sequence 7"
        );
        // Far ahead is refused (and so never becomes the reference).
        assert_eq!(
            check(u64::MAX, 100_000_000, 42).unwrap_err().field(),
            "sequence"
        );
        assert_eq!(
            check(8, 100_000_000 + 3_600_000_001, 42)
                .unwrap_err()
                .field(),
            "capture_time_us"
        );
        // A little back is a late frame; far back is a clock reset.
        assert_eq!(
            check(8, 99_000_000, 42).unwrap_err().field(),
            "capture_time_us"
        );
        assert_eq!(check(8, 1_000, 42), Ok(Continuity::ClockReset));
        // A new boot id, or sequence 1 again, is a reboot whatever the times.
        assert_eq!(check(1, 5, 43), Ok(Continuity::Reboot));
        assert_eq!(check(3, 5, 43), Ok(Continuity::Reboot));
        assert_eq!(check(1, 5, 0), Ok(Continuity::Reboot));
        // A reference far ahead (a reboot frame or a first frame may carry any
        // sequence) does not lock out the robot's own, lower sequence numbers.
        let far = FrameOrder {
            last_sequence: Some(u64::MAX),
            ..order
        };
        let mut own = frame();
        (own.sequence, own.capture_time_us, own.boot_id) = (8, 100_000_000, 0);
        assert_eq!(
            validate_frame(&own, far, &map, 16, 0).map(|(_, c)| c),
            Ok(Continuity::Reboot)
        );
        // Within the step, behind is still stale.
        let near = FrameOrder {
            last_sequence: Some(1_000_007),
            ..order
        };
        assert!(validate_frame(&own, near, &map, 16, 0).is_err());
        // Before the first frame (or after a reset) anything in range goes.
        let f = frame();
        assert!(validate_frame(&f, FrameOrder::default(), &map, 16, 0).is_ok());
    }

    #[test]
    fn a_run_of_stale_frames_in_order_among_themselves_overtakes_a_reference_ahead() {
        let map = four_legged_2005();
        // The last accepted frame was 500,000 ahead of the robot's own count.
        let mut order = FrameOrder {
            last_sequence: Some(500_008),
            last_capture_time_us: Some(100_000_000),
            last_boot_id: 0,
            stale: StaleRun::default(),
        };
        let own = |sequence: u64| {
            let mut f = frame();
            (f.sequence, f.capture_time_us, f.boot_id) =
                (sequence, 100_000_000 + sequence * 33_333, 0);
            f
        };
        for k in 1..STALE_RUN_TO_RESTART as u64 {
            let e = validate_frame(&own(8 + k), order, &map, 16, 0).unwrap_err();
            assert!(e.is_out_of_order(), "{e}");
            order.refused_as_stale(&own(8 + k));
        }
        let third = own(8 + STALE_RUN_TO_RESTART as u64);
        assert_eq!(
            validate_frame(&third, order, &map, 16, 0).map(|(_, c)| c),
            Ok(Continuity::Overtaken)
        );
        // Stale frames that are not in order among themselves (a replay of one old
        // frame) never overtake.
        let mut replay = FrameOrder {
            stale: StaleRun::default(),
            ..order
        };
        for _ in 0..10 {
            assert!(validate_frame(&own(9), replay, &map, 16, 0).is_err());
            replay.refused_as_stale(&own(9));
        }
        assert_eq!(replay.stale.count, 1);
        // A stale frame with a bad value of its own is refused for that value, and does
        // not count toward a run.
        let mut bad = own(9);
        bad.odometry.dx = f64::NAN;
        let fresh = FrameOrder {
            stale: StaleRun::default(),
            ..order
        };
        let e = validate_frame(&bad, fresh, &map, 16, 0).unwrap_err();
        assert!(!e.is_out_of_order(), "{e}");
        assert_eq!(e.field(), "odometry.dx");
        // The frame that ends a run is held to the steps of an in-order frame.
        let mut leap = own(8 + STALE_RUN_TO_RESTART as u64);
        leap.capture_time_us += MAX_CAPTURE_STEP_US + 1;
        assert!(validate_frame(&leap, order, &map, 16, 0).is_err());
    }
}
