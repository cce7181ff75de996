//! The read commands: `locus fields`, `locus field`, `locus world` (and
//! `world --watch`), as aligned tables or JSON.

use super::table::{Align, print, spelling};
use locus_client::proto;
use locus_client::{ClientError, LocusClient};
use serde_json::{Value, json};

const L: Align = Align::Left;
const R: Align = Align::Right;

fn preset_name(map: &proto::FieldMap) -> Option<&str> {
    (!map.preset.is_empty()).then_some(map.preset.as_str())
}

fn fusion_name(f: &proto::Field) -> String {
    match proto::BallFusionMode::try_from(f.ball_fusion) {
        Ok(proto::BallFusionMode::BeliefMerge) => "belief-merge".into(),
        _ => "percept-relations".into(),
    }
}

fn colour(c: i32) -> String {
    proto::Color::try_from(c).map_or("unspecified".into(), |c| {
        spelling(c.as_str_name(), "COLOR_")
    })
}

fn xy(v: Option<proto::Vec2>) -> [f64; 2] {
    let v = v.unwrap_or_default();
    [v.x, v.y]
}

/// `fields` as JSON: one object per field.
pub fn fields_json(fields: &[proto::Field]) -> Value {
    Value::Array(
        fields
            .iter()
            .map(|f| {
                let map = f.map.clone().unwrap_or_default();
                json!({
                    "field_id": f.field_id,
                    "preset": preset_name(&map),
                    "ball_fusion": fusion_name(f),
                    "robots": f.robot_count,
                    "landmarks": map.landmarks.len(),
                    "goals": map.goals.len(),
                    "walls": map.walls.len(),
                })
            })
            .collect(),
    )
}

/// The columns of `locus fields`, with their alignment.
pub const FIELD_COLUMNS: [(&str, Align); 7] = [
    ("FIELD", L),
    ("PRESET", L),
    ("BALL FUSION", L),
    ("ROBOTS", R),
    ("LANDMARKS", R),
    ("GOALS", R),
    ("WALLS", R),
];

/// One field's row of `locus fields`.
pub fn field_row(f: &proto::Field) -> Vec<String> {
    let map = f.map.clone().unwrap_or_default();
    vec![
        f.field_id.clone(),
        preset_name(&map).unwrap_or("custom").into(),
        fusion_name(f),
        f.robot_count.to_string(),
        map.landmarks.len().to_string(),
        map.goals.len().to_string(),
        map.walls.len().to_string(),
    ]
}

pub async fn fields(client: &mut LocusClient, json: bool) -> Result<(), ClientError> {
    let fields = client.list_fields().await?;
    if json {
        println!("{}", fields_json(&fields));
        return Ok(());
    }
    let rows: Vec<Vec<String>> = fields.iter().map(field_row).collect();
    let header: Vec<&str> = FIELD_COLUMNS.iter().map(|(name, _)| *name).collect();
    let align: Vec<Align> = FIELD_COLUMNS.iter().map(|(_, a)| *a).collect();
    print(&header, &align, &rows);
    Ok(())
}

/// One field's map as JSON (positions in m, field frame).
pub fn field_json(f: &proto::Field) -> Value {
    let map = f.map.clone().unwrap_or_default();
    json!({
        "field_id": f.field_id,
        "preset": preset_name(&map),
        "ball_fusion": fusion_name(f),
        "robots": f.robot_count,
        "landmarks": map.landmarks.iter().map(|l| json!({
            "id": l.id,
            "position_m": xy(l.position),
            "radius_m": l.radius,
            "height_m": l.height,
            "top_color": colour(l.top_color),
            "bottom_color": colour(l.bottom_color),
        })).collect::<Vec<_>>(),
        "goals": map.goals.iter().map(|g| json!({
            "id": g.id,
            "color": colour(g.color),
            "left_post_m": xy(g.left_post),
            "right_post_m": xy(g.right_post),
        })).collect::<Vec<_>>(),
        "walls": map.walls.iter().map(|w| json!({
            "start_m": xy(w.start),
            "end_m": xy(w.end),
            "height_m": w.height,
            "color": colour(w.color),
        })).collect::<Vec<_>>(),
    })
}

fn m(v: f64) -> String {
    format!("{v:+.3}")
}

pub async fn field(
    client: &mut LocusClient,
    field_id: &str,
    json: bool,
) -> Result<(), ClientError> {
    let f = client.get_field(field_id).await?;
    if json {
        println!("{}", field_json(&f));
        return Ok(());
    }
    let map = f.map.clone().unwrap_or_default();
    println!(
        "field {} (preset {}, ball fusion {}, {} robots)",
        f.field_id,
        preset_name(&map).unwrap_or("custom"),
        fusion_name(&f),
        f.robot_count
    );
    let mut rows = Vec::new();
    for l in &map.landmarks {
        let [x, y] = xy(l.position);
        rows.push(vec![
            "beacon".into(),
            l.id.clone(),
            m(x),
            m(y),
            format!("{:.3}", l.radius),
            format!("{}/{}", colour(l.top_color), colour(l.bottom_color)),
        ]);
    }
    for g in &map.goals {
        for (post, p) in [("left post", g.left_post), ("right post", g.right_post)] {
            let [x, y] = xy(p);
            rows.push(vec![
                "goal".into(),
                format!("{} {post}", g.id),
                m(x),
                m(y),
                "".into(),
                colour(g.color),
            ]);
        }
    }
    for (i, w) in map.walls.iter().enumerate() {
        for (end, p) in [("start", w.start), ("end", w.end)] {
            let [x, y] = xy(p);
            rows.push(vec![
                "wall".into(),
                format!("{} {end}", i + 1),
                m(x),
                m(y),
                "".into(),
                colour(w.color),
            ]);
        }
    }
    print(
        &["KIND", "ID", "X (m)", "Y (m)", "RADIUS (m)", "COLOUR"],
        &[L, L, R, R, R, L],
        &rows,
    );
    Ok(())
}

fn localizer_name(kind: i32) -> String {
    proto::LocalizerKind::try_from(kind).map_or("mcl".into(), |k| match k {
        proto::LocalizerKind::Unspecified => "mcl".into(),
        k => spelling(k.as_str_name(), "LOCALIZER_KIND_"),
    })
}

/// A pose entropy the localizer can give: None for the border localizers' Gaussian
/// belief when the server sends 0 (its histogram entropy, clamped below one cell).
pub fn pose_entropy(kind: i32, bits: f64) -> Option<f64> {
    let gaussian = matches!(
        proto::LocalizerKind::try_from(kind),
        Ok(proto::LocalizerKind::BorderKalman | proto::LocalizerKind::BorderFixedGain)
    );
    (!(gaussian && bits <= 0.0)).then_some(bits)
}

/// A world state as JSON (m, rad, bits; null where not available).
pub fn world_json(w: &proto::World) -> Value {
    let robots: Vec<Value> = w
        .robots
        .iter()
        .map(|r| {
            let est = r.pose.unwrap_or_default();
            let p = est.pose.unwrap_or_default();
            json!({
                "robot_id": r.robot_id,
                "team": r.team,
                "localizer": localizer_name(r.localizer),
                "frames": r.frames,
                "x_m": p.x,
                "y_m": p.y,
                "theta_rad": p.theta,
                "entropy_bits": pose_entropy(r.localizer, est.entropy_bits),
                "quality": proto::Quality::try_from(est.quality)
                    .map_or("unknown".into(), |q| spelling(q.as_str_name(), "QUALITY_")),
            })
        })
        .collect();
    let ball = w.ball.as_ref().map(|b| {
        let p = b.position.unwrap_or_default();
        let v = b.velocity.unwrap_or_default();
        json!({
            "available": b.available,
            "x_m": p.x,
            "y_m": p.y,
            "vx_mps": v.x,
            "vy_mps": v.y,
            "entropy_bits": b.available.then_some(b.entropy_bits),
        })
    });
    json!({
        "field_id": w.field_id,
        "server_time_us": w.server_time_us,
        "robots": robots,
        "ball": ball,
    })
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.digits$}"))
}

fn print_world(w: &proto::World) {
    let v = world_json(w);
    let num = |x: &Value, d: usize| opt(x.as_f64(), d);
    let mut rows: Vec<Vec<String>> = v["robots"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|r| {
            vec![
                format!("robot {}", r["robot_id"].as_str().unwrap_or("")),
                r["team"].as_str().unwrap_or("").into(),
                r["localizer"].as_str().unwrap_or("").into(),
                r["frames"].to_string(),
                num(&r["x_m"], 3),
                num(&r["y_m"], 3),
                num(&r["theta_rad"], 3),
                num(&r["entropy_bits"], 2),
                r["quality"].as_str().unwrap_or("").into(),
            ]
        })
        .collect();
    if let Some(b) = v["ball"].as_object() {
        let available = b["available"].as_bool().unwrap_or(false);
        rows.push(vec![
            "ball".into(),
            "".into(),
            "".into(),
            "".into(),
            if available {
                num(&b["x_m"], 3)
            } else {
                "–".into()
            },
            if available {
                num(&b["y_m"], 3)
            } else {
                "–".into()
            },
            "".into(),
            num(&b["entropy_bits"], 2),
            if available {
                "available"
            } else {
                "unavailable"
            }
            .into(),
        ]);
    }
    print(
        &[
            "",
            "TEAM",
            "LOCALIZER",
            "FRAMES",
            "X (m)",
            "Y (m)",
            "θ (rad)",
            "ENTROPY (bits)",
            "QUALITY",
        ],
        &[L, L, L, R, R, R, R, R, L],
        &rows,
    );
}

pub async fn world(
    client: &mut LocusClient,
    field_id: &str,
    json: bool,
) -> Result<(), ClientError> {
    let w = client.get_world(field_id, 0).await?;
    if json {
        println!("{}", world_json(&w));
    } else {
        print_world(&w);
    }
    Ok(())
}

/// Follows WatchWorld: one table (or one JSON line) per snapshot, until Ctrl-C, the
/// end of the stream, or `count` snapshots.
pub async fn watch(
    client: &mut LocusClient,
    field_id: &str,
    rate_hz: f64,
    count: Option<u64>,
    json: bool,
) -> Result<(), ClientError> {
    let mut stream = client.watch_world(field_id, rate_hz, 0).await?;
    let mut seen = 0u64;
    while count.is_none_or(|n| seen < n) {
        let next = tokio::select! {
            w = stream.message() => w?,
            _ = tokio::signal::ctrl_c() => None,
        };
        let Some(w) = next else { break };
        seen += 1;
        if json {
            println!("{}", world_json(&w));
        } else {
            if seen > 1 {
                println!();
            }
            println!(
                "field {} at server time {:.3} s",
                w.field_id,
                w.server_time_us as f64 / 1e6
            );
            print_world(&w);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_border_localizer_zero_entropy_is_not_available() {
        let kalman = proto::LocalizerKind::BorderKalman as i32;
        let mcl = proto::LocalizerKind::Mcl as i32;
        assert_eq!(pose_entropy(kalman, 0.0), None);
        assert_eq!(pose_entropy(kalman, 1.5), Some(1.5));
        assert_eq!(pose_entropy(mcl, 0.0), Some(0.0));
        let w = proto::World {
            field_id: "walled".into(),
            robots: vec![proto::RobotState {
                robot_id: "b".into(),
                localizer: kalman,
                pose: Some(proto::PoseEstimate::default()),
                ..Default::default()
            }],
            ..Default::default()
        };
        let v = world_json(&w);
        assert_eq!(v["robots"][0]["localizer"], "border-kalman");
        assert!(v["robots"][0]["entropy_bits"].is_null());
        assert!(v["ball"].is_null());
    }
}
