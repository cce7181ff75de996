//! The paper's Experiments A and B through the real gRPC API: two robots, each seeing
//! one landmark and the ball, neither localized, Table-1 noise correlated within each
//! image, fixed seed. The same frames go to a PERCEPT_RELATIONS field and a
//! BELIEF_MERGE field, so the two methods are compared on identical input.

use locus_client::frames::Pose;
use locus_client::noise::NoiseModel;
use locus_client::proto;
use locus_client::{FrameStream, RobotSpec};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::experiments::{Viewer, frame};
use rand::SeedableRng;
use rand::rngs::StdRng;

const FRAME_US: u64 = 33_333;

struct Outcome {
    relations: proto::BallEstimate,
    merged: proto::BallEstimate,
}

fn dist(a: &proto::Vec2, b: (f64, f64)) -> f64 {
    (a.x - b.0).hypot(a.y - b.1)
}

/// Streams `frames` frames from every viewer into both fields and returns both balls.
async fn run(viewers: &[Viewer], ball: (f64, f64), frames: u64, seed: u64) -> Outcome {
    // LOCUS_SEED overrides the fixed seed, for sweeping many seeds by hand.
    let seed = std::env::var("LOCUS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(seed);
    let server = TestServer::start(ServerConfig::default()).await;
    let mut c = server.client().await;
    let fields = [
        ("relations", proto::BallFusionMode::PerceptRelations),
        ("merged", proto::BallFusionMode::BeliefMerge),
    ];
    let mut map = None;
    for (id, mode) in fields {
        let f = c.create_field(id, "four-legged-2005", mode).await.unwrap();
        map = f.map;
        for v in viewers {
            c.register_robot(&RobotSpec {
                field_id: id.into(),
                robot_id: v.robot_id.clone(),
                team: "blue".into(),
                localizer: proto::LocalizerKind::Mcl,
                initial_pose: None,
                ignore_modeled_ball: false,
            })
            .await
            .unwrap();
        }
    }
    let map = map.unwrap();
    let mut streams: Vec<Vec<FrameStream>> = Vec::new();
    for _ in fields {
        let mut per_field = Vec::new();
        for _ in viewers {
            per_field.push(c.open_frame_stream().await.unwrap());
        }
        streams.push(per_field);
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let still = proto::Odometry::default();
    for k in 1..=frames {
        for (vi, v) in viewers.iter().enumerate() {
            let capture = k * FRAME_US + vi as u64 * 1_000;
            let f = frame(
                &map,
                v,
                "relations",
                k,
                capture,
                ball,
                still,
                NoiseModel::default(),
                &mut rng,
            );
            for (fi, (field_id, _)) in fields.iter().enumerate() {
                let mut f = f.clone();
                f.field_id = field_id.to_string();
                let e = streams[fi][vi].exchange(f).await.unwrap();
                assert_eq!(e.sequence, k);
                if std::env::var("LOCUS_DEBUG").is_ok() {
                    let b = e.ball.unwrap();
                    let p = b.position.unwrap();
                    let pose = e.pose.unwrap();
                    let pp = pose.pose.unwrap();
                    println!(
                        "{field_id:>9} k={k:2} {} ball ({:+.2},{:+.2}) H={:.2} modes={} | pose ({:+.2},{:+.2},{:+.2}) H={:.2} q={}",
                        v.robot_id,
                        p.x,
                        p.y,
                        b.entropy_bits,
                        b.modes.len(),
                        pp.x,
                        pp.y,
                        pp.theta,
                        pose.entropy_bits,
                        pose.quality
                    );
                }
            }
        }
    }
    let relations = c.get_world("relations", 0).await.unwrap().ball.unwrap();
    let merged = c.get_world("merged", 0).await.unwrap().ball.unwrap();
    server.stop().await.unwrap();
    Outcome { relations, merged }
}

fn viewer(id: &str, x: f64, y: f64, theta: f64, flags: &[&str], goals: &[&str]) -> Viewer {
    Viewer {
        robot_id: id.into(),
        pose: Pose { x, y, theta },
        flags: flags.iter().map(|s| s.to_string()).collect(),
        goals: goals.iter().map(|s| s.to_string()).collect(),
        sees_ball: true,
    }
}

/// The ball lies still: scattered single-frame fixes must not make it roll.
fn assert_still(b: &proto::BallEstimate) {
    let v = b.velocity.unwrap_or_default();
    let speed = v.x.hypot(v.y);
    assert!(speed < 0.1, "a still ball reported at {speed:.2} m/s");
}

fn report(name: &str, ball: (f64, f64), o: &Outcome) {
    for (method, b) in [
        ("percept relations", &o.relations),
        ("belief merge", &o.merged),
    ] {
        let p = b.position.unwrap();
        let v = b.velocity.unwrap_or_default();
        println!(
            "{name} {method:>17}: ball ({:+.3}, {:+.3}) error {:.3} m, velocity ({:+.2}, {:+.2}) m/s, entropy {:.2} bits, {} modes {:?}",
            p.x,
            p.y,
            dist(&p, ball),
            v.x,
            v.y,
            b.entropy_bits,
            b.modes.len(),
            b.modes
                .iter()
                .map(|m| (m.weight * 100.0).round() / 100.0)
                .collect::<Vec<_>>()
        );
    }
}

/// Experiment A: two robots in front of the two flags on the +y side, the ball between
/// them; each sees its flag and the ball (both within a 57° camera).
///
/// Over seeds 1–20 (`LOCUS_SEED=N`): 18 end within 10 cm, the other two 0.15 and
/// 0.18 m off; the entropy margin over BELIEF_MERGE holds in all, and the still
/// ball is reported still (below 0.1 m/s) in all.
#[tokio::test]
async fn experiment_a_two_flags() {
    let ball = (0.0, 0.6);
    let viewers = [
        viewer("r1", -0.5, -0.4, 1.5, &["yellow-over-pink"], &[]),
        viewer("r2", 0.5, -0.4, 1.6, &["sky-blue-over-pink"], &[]),
    ];
    let o = run(&viewers, ball, 30, 1).await;
    report("A", ball, &o);
    assert!(o.relations.available && o.merged.available);
    let p = o.relations.position.unwrap();
    assert!(
        dist(&p, ball) < 0.10,
        "percept relations put the ball {:.3} m off",
        dist(&p, ball)
    );
    assert_still(&o.relations);
    assert!(
        o.relations.entropy_bits <= o.merged.entropy_bits - 2.0,
        "entropy {:.2} bits (relations) vs {:.2} bits (merge)",
        o.relations.entropy_bits,
        o.merged.entropy_bits
    );
}

/// Experiment B: one robot sees a flag and the ball, the other the sky-blue goal and
/// the ball. At most two modes remain and the truth is within 15 cm of one of them.
/// Over seeds 1–20 the dominant mode is within 7.3 cm in all, and the ball still in
/// all; the 2-bit margin fails in three (by 0.01, 0.09 and 0.9 bits), where
/// BELIEF_MERGE itself ended concentrated (3.8–4.5 bits) or two modes stayed.
#[tokio::test]
async fn experiment_b_flag_and_goal() {
    let ball = (1.8, 0.3);
    let viewers = [
        viewer("r1", 0.2, 0.5, 0.35, &["sky-blue-over-pink"], &[]),
        viewer("r2", 0.8, -0.2, 0.2, &[], &["sky-blue-goal"]),
    ];
    let o = run(&viewers, ball, 30, 1).await;
    report("B", ball, &o);
    let modes = &o.relations.modes;
    assert!(
        !modes.is_empty() && modes.len() <= 2,
        "{} modes",
        modes.len()
    );
    let nearest = modes
        .iter()
        .map(|m| dist(m.position.as_ref().unwrap(), ball))
        .fold(f64::INFINITY, f64::min);
    assert!(nearest < 0.15, "nearest mode {nearest:.3} m from the ball");
    assert_still(&o.relations);
    assert!(
        o.relations.entropy_bits <= o.merged.entropy_bits - 2.0,
        "entropy {:.2} bits (relations) vs {:.2} bits (merge)",
        o.relations.entropy_bits,
        o.merged.entropy_bits
    );
}
