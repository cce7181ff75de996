//! Diagnostic (ignored; run by hand): `locus sim placements` without gRPC — the ball
//! model fed the relations of the simulated frames directly, beside the grid optimum
//! of the same relations' costs, the batch ML (robots keep their pose over the frames)
//! the server's batch fix of the same images (`ball::batch_fix`, from the filter's
//! estimate and from the true ball) and, with `PER_FRAME_ML=1`, the batch ML that gives every image its own pose (the
//! best any estimator that eliminates the pose per image could do). Deterministic, so
//! two estimator versions can be compared on the very same frames:
//!
//! `TRIALS=150 NOISE=camera [SENSORS=cam.toml] cargo test --release -p locus-tests --test placements_offline -- --ignored --nocapture`
//!
//! Only trials without a localized robot and with a unique ML fix count.

use locus_client::noise::{ImageNoise, NoiseModel};
use locus_client::sim::ml::{MlFrame, MlOptions, MlProblem, MlRobot, MlSolution};
use locus_client::sim::placements::{AMBIGUOUS_M, placement, quantile};
use locus_client::sim::world::{others, percepts};
use locus_field::geometry::{Rect, Vec2, normalize_angle};
use locus_field::observation::{AiboCamera, distance_from_width};
use locus_field::sensor_model::SensorModel;
use locus_proto::convert;
use locus_server::filters::{
    BallModel, BallModelParams, BallPercept, BatchFixParams, FixImage, FixProblem, FixRobot,
    FlagPercept, GoalPercept, Locus, Relation, flag_ball_relation, goal_ball_relation,
};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// The point of least summed cost: a 5 cm grid over the carpet, then halving steps.
fn grid_optimum(relations: &[Relation], carpet: Rect) -> Vec2 {
    let cost = |p: Vec2| relations.iter().map(|r| r.cost(p)).sum::<f64>();
    let mut best = (f64::INFINITY, Vec2::zeros());
    let (nx, ny) = (
        ((carpet.x_max - carpet.x_min) / 0.05) as usize,
        ((carpet.y_max - carpet.y_min) / 0.05) as usize,
    );
    for i in 0..=nx {
        for j in 0..=ny {
            let p = Vec2::new(
                carpet.x_min + 0.05 * i as f64,
                carpet.y_min + 0.05 * j as f64,
            );
            let c = cost(p);
            if c < best.0 {
                best = (c, p);
            }
        }
    }
    let mut step = 0.025;
    while step > 0.002 {
        let centre = best.1;
        for dx in -2..=2 {
            for dy in -2..=2 {
                let p = centre + Vec2::new(f64::from(dx) * step, f64::from(dy) * step);
                let c = cost(p);
                if c < best.0 {
                    best = (c, p);
                }
            }
        }
        step /= 2.0;
    }
    best.1
}

fn error(s: &MlSolution, truth: Vec2) -> f64 {
    (Vec2::new(s.ball.0, s.ball.1) - truth).norm()
}

#[test]
#[ignore]
fn placements_offline() {
    let env = |k: &str| std::env::var(k).ok();
    let trials: usize = env("TRIALS").and_then(|v| v.parse().ok()).unwrap_or(60);
    let noise = match env("NOISE").as_deref() {
        Some("table1") => NoiseModel::default(),
        _ => NoiseModel::camera(),
    };
    let per_frame_ml = env("PER_FRAME_ML").is_some();
    let fmap = locus_field::presets::four_legged_2005();
    let map = convert::map_to_proto(&fmap);
    let camera = AiboCamera::default();
    // SENSORS=file: the sensor model of a server config (`locus sim calibrate`'s).
    // A relative path is taken from the workspace root (cargo runs tests in `tests/`).
    let sensors = env("SENSORS").map_or_else(SensorModel::default, |f| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(&f);
        let text = std::fs::read_to_string(&path).expect("SENSORS file");
        locus_server::config::ServerConfig::from_toml(&text)
            .expect("SENSORS config")
            .sensor_model
    });
    let mut rng = StdRng::seed_from_u64(7 ^ 0x91ace);
    let (mut filter, mut grid, mut ml_all, mut ml_frames) = (vec![], vec![], vec![], vec![]);
    // z² of every relation at the true ball, by locus: calibrated σ give χ²₁.
    let (mut z2_circle, mut z2_goal) = (vec![], vec![]);
    let (mut fix_all, mut fix_truth, mut fix_time_s) = (vec![], vec![], 0.0);
    for i in 0..trials {
        let p = placement(&map, &camera, i, &mut rng);
        let mut model = BallModel::new(BallModelParams::default(), fmap.carpet, 1000 + i as u64);
        let mut relations = Vec::new();
        // Still robots: every image at offset identity, no pose prior (not localized).
        let mut fix_robots: Vec<FixRobot> = p
            .robots
            .iter()
            .map(|_| FixRobot {
                images: vec![],
                prior: None,
                start: None,
            })
            .collect();
        let mut ml: Vec<MlRobot> = p.robots.iter().map(|_| MlRobot::default()).collect();
        let poses: Vec<_> = p.robots.iter().map(|r| r.pose).collect();
        for k in 0..30 {
            for (r, robot) in p.robots.iter().enumerate() {
                let t_us = ((k + 1) as f64 / 30.0 * 1e6) as u64 + 1000 * r as u64;
                let img = ImageNoise::new(noise, &mut rng);
                let view = robot.view();
                let others = others(&poses, r);
                let (ball, flags, goals) = percepts(
                    &map,
                    &camera,
                    &view,
                    &robot.pose,
                    0.0,
                    Some(p.ball),
                    &others,
                    &img,
                    &mut rng,
                );
                ml[r].frames.push(MlFrame {
                    ball,
                    flags: flags.clone(),
                    goals: goals.clone(),
                });
                let flags: Vec<FlagPercept> = flags
                    .iter()
                    .filter_map(|f| {
                        let landmark = fmap.landmark_index(&f.landmark_id)?;
                        let width = normalize_angle(f.left_bearing - f.right_bearing);
                        Some(FlagPercept {
                            landmark,
                            left_bearing: f.left_bearing,
                            right_bearing: f.right_bearing,
                            distance: f.distance.unwrap_or_else(|| {
                                distance_from_width(fmap.landmarks[landmark].radius, width)
                            }),
                            width_derived: f.distance.is_none(),
                        })
                    })
                    .collect();
                let goals: Vec<GoalPercept> = goals
                    .iter()
                    .filter_map(|g| {
                        Some(GoalPercept {
                            goal: fmap.goal_index(&g.goal_id)?,
                            left_post_bearing: g.left_post_bearing,
                            right_post_bearing: g.right_post_bearing,
                        })
                    })
                    .collect();
                let ball = ball.map(|b| BallPercept {
                    bearing: b.bearing,
                    distance: b.distance,
                    width_derived: b.distance_from_width,
                });
                fix_robots[r].images.push(FixImage {
                    capture_us: t_us,
                    offset: Default::default(),
                    ball,
                    flags: flags.clone(),
                    goals: goals.clone(),
                });
                let Some(ball) = ball else { continue };
                let mut frame_relations: Vec<Relation> = flags
                    .iter()
                    .map(|f| flag_ball_relation(&fmap, f, &ball, &sensors))
                    .collect();
                for g in &goals {
                    frame_relations.extend(goal_ball_relation(&fmap, g, &ball, &sensors));
                }
                model.update(&frame_relations, t_us, t_us);
                relations.extend(frame_relations);
            }
        }
        if p.robots.iter().any(|r| r.localized) {
            continue;
        }
        let solutions = MlProblem::new(&map, &noise, &ml).solve(&MlOptions::default());
        let truth = Vec2::new(p.ball.0, p.ball.1);
        for r in &relations {
            match r.locus {
                Locus::Circle { .. } => z2_circle.push(r.z2(truth)),
                Locus::Polyline(_) => z2_goal.push(r.z2(truth)),
                Locus::Point(_) | Locus::Gaussian(_) => {}
            }
        }
        let Some(best) = solutions.first() else {
            continue;
        };
        let far = |s: &MlSolution| {
            (Vec2::new(s.ball.0, s.ball.1) - Vec2::new(best.ball.0, best.ball.1)).norm()
                > AMBIGUOUS_M
        };
        if solutions.iter().any(far) {
            continue;
        }
        let e_ml = error(best, truth);
        // The server's batch fix over the same images, started at the filter's
        // estimate (as the server does) and at the true ball (its own optimum).
        let fe = model.estimate().position;
        let t_end = fix_robots
            .iter()
            .flat_map(|r| r.images.iter().map(|i| i.capture_us))
            .max()
            .unwrap_or(0);
        let fix = FixProblem::new(
            &fmap,
            &sensors,
            BatchFixParams::default(),
            &fix_robots,
            t_end,
            BallModelParams::default().deceleration_mps2,
        );
        let started = std::time::Instant::now();
        let e_fix = fix
            .solve(fe, Vec2::zeros())
            .map_or(f64::NAN, |f| (f.position - truth).norm());
        fix_time_s += started.elapsed().as_secs_f64();
        let e_fix_truth = fix
            .solve(truth, Vec2::zeros())
            .map_or(f64::NAN, |f| (f.position - truth).norm());
        fix_all.push(e_fix);
        fix_truth.push(e_fix_truth);
        let e_filter = (model.estimate().position - truth).norm();
        let e_grid = (grid_optimum(&relations, fmap.carpet) - truth).norm();
        let e_frames = per_frame_ml.then(|| {
            let split: Vec<MlRobot> = ml
                .iter()
                .flat_map(|r| {
                    r.frames.iter().map(|f| MlRobot {
                        frames: vec![f.clone()],
                        prior: None,
                    })
                })
                .collect();
            let s = MlProblem::new(&map, &noise, &split).solve(&MlOptions::default());
            s.first().map_or(f64::NAN, |b| error(b, truth))
        });
        println!(
            "trial {i:3} {:?}: filter {e_filter:.3} batch fix {e_fix:.3} relations' optimum {e_grid:.3} ML {e_ml:.3} per-image-pose ML {:.3}",
            p.robots
                .iter()
                .map(|r| r.landmark.as_str())
                .collect::<Vec<_>>(),
            e_frames.unwrap_or(f64::NAN)
        );
        filter.push(e_filter);
        grid.push(e_grid);
        ml_all.push(e_ml);
        ml_frames.extend(e_frames.filter(|e| e.is_finite()));
    }
    let q = |v: &[f64], x| quantile(v, x).unwrap_or(f64::NAN);
    println!(
        "{} unique trials, median / p90 (m): filter {:.3} / {:.3}, relations' optimum {:.3} / {:.3}, ML {:.3} / {:.3}, per-image-pose ML {:.3} / {:.3}",
        filter.len(),
        q(&filter, 0.5),
        q(&filter, 0.9),
        q(&grid, 0.5),
        q(&grid, 0.9),
        q(&ml_all, 0.5),
        q(&ml_all, 0.9),
        q(&ml_frames, 0.5),
        q(&ml_frames, 0.9),
    );
    println!(
        "batch fix: from the filter {:.3} / {:.3}, from the true ball {:.3} / {:.3}, {:.2} ms per fix",
        q(&fix_all, 0.5),
        q(&fix_all, 0.9),
        q(&fix_truth, 0.5),
        q(&fix_truth, 0.9),
        1e3 * fix_time_s / fix_all.len().max(1) as f64
    );
    for (name, z2) in [("flag circles", &z2_circle), ("goal loci", &z2_goal)] {
        let beyond = z2.iter().filter(|z| **z > 9.0).count() as f64 / z2.len().max(1) as f64;
        println!(
            "{name}: {} relations, z² at the true ball median {:.2}, beyond 3σ {:.1} % (χ²₁: 0.45, 0.3 %)",
            z2.len(),
            q(z2, 0.5),
            100.0 * beyond
        );
    }
    assert!(!filter.is_empty(), "no unique trial");
}
