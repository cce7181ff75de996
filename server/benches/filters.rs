//! Filter update costs: the ball model (1000 particles, KLD-sampled and not) with one
//! flag + one goal relation, the cost per 1000 particles of each kind of relation (flag, goal, a
//! localized robot's own ball percept), and MCL (300 particles,
//! and KLD-sampled) with four landmark observations and the modeled ball, and the
//! ball's batch fix over a second of images of still robots (three robots, 30 images
//! each; and the same robots walking, so no image pools with another).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use locus_field::geometry::{Odometry, Pose2, Vec2};
use locus_field::presets::four_legged_2005;
use locus_field::sensor_model::SensorModel;
use locus_server::filters::MotionNoise;
use locus_server::filters::{BallEstimate, BallMode};
use locus_server::filters::{BallModel, BallModelParams, FrameRelations};
use locus_server::filters::{BallPercept, FlagPercept, Frame, GoalPercept, LineSegment};
use locus_server::filters::{BatchFixParams, FixImage, FixProblem, FixRobot};
use locus_server::filters::{BorderKalman, BorderKalmanParams, BorderUpdate};
use locus_server::filters::{FrameContext, PoseBelief, SelfLocalizer};
use locus_server::filters::{Mcl, MclParams};
use locus_server::filters::{Relation, flag_ball_relation, goal_ball_relation, own_ball_relation};
use nalgebra::{Matrix2, Matrix3};
use std::hint::black_box;

fn flag(map: &locus_field::map::FieldMap, pose: &Pose2, i: usize) -> FlagPercept {
    FlagPercept::seen_from(map, pose, i).expect("outside the beacon")
}

fn ball_percept(pose: &Pose2, ball: Vec2) -> BallPercept {
    let r = pose.to_robot(ball);
    BallPercept {
        bearing: r.y.atan2(r.x),
        distance: r.norm(),
        width_derived: false,
    }
}

fn relations() -> (Relation, Relation) {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let ball = Vec2::new(1.8, 0.3);
    let p1 = Pose2::new(0.2, 0.5, 0.35);
    let p2 = Pose2::new(0.8, -0.2, 0.2);
    let g = &map.goals[0];
    let goal = GoalPercept {
        goal: 0,
        left_post_bearing: Some(p2.bearing_to(g.left())),
        right_post_bearing: Some(p2.bearing_to(g.right())),
    };
    (
        flag_ball_relation(&map, &flag(&map, &p1, 0), &ball_percept(&p1, ball), &sm),
        goal_ball_relation(&map, &goal, &ball_percept(&p2, ball), &sm).expect("goal seen"),
    )
}

fn ball_model(c: &mut Criterion) {
    let map = four_legged_2005();
    let (flag_rel, goal_rel) = relations();
    let both = [flag_rel.clone(), goal_rel.clone()];
    // By default KLD-sampling runs this converged ball with `min_particles` (500;
    // the first row prints the count); the second row keeps all 1000.
    let all = BallModelParams {
        kld_epsilon: 0.0,
        ..BallModelParams::default()
    };
    for (name, params) in [
        (
            "ball update, 1000 particles, flag + goal relation",
            BallModelParams::default(),
        ),
        (
            "ball update, 1000 particles, KLD-sampling off, flag + goal relation",
            all,
        ),
    ] {
        let mut model = BallModel::new(params, map.carpet, 1);
        let mut t = 0u64;
        for _ in 0..30 {
            t += 33_333;
            model.update(&both, t, t);
        }
        eprintln!(
            "{name}: {} particles after 30 frames",
            model.sample(usize::MAX).len()
        );
        c.bench_function(name, |b| {
            b.iter(|| {
                t += 33_333;
                black_box(model.update(black_box(&both), t, t));
            })
        });
    }
    // Five robots' frames of one field (flag + goal relation each, 1–5 ms apart): one
    // update per frame against one fused pass over all five.
    let mut group = c.benchmark_group("ball, 5 frames of one field, 1000 particles");
    let mut one_by_one = BallModel::new(BallModelParams::default(), map.carpet, 1);
    let mut t = 0u64;
    group.bench_function("one update per frame", |b| {
        b.iter(|| {
            t += 33_333;
            for k in 0..5 {
                black_box(one_by_one.update(black_box(&both), t + k * 1_000, t));
            }
        })
    });
    let mut fused = BallModel::new(BallModelParams::default(), map.carpet, 1);
    let mut t = 0u64;
    group.bench_function("one fused pass", |b| {
        b.iter(|| {
            t += 33_333;
            let frames: Vec<FrameRelations<'_>> = (0..5)
                .map(|k| FrameRelations {
                    relations: &both,
                    capture_us: t + k * 1_000,
                    receive_us: t,
                })
                .collect();
            black_box(fused.update_batch(black_box(&frames)));
        })
    });
    group.finish();
    // Cost of evaluating one relation for every particle (no resampling), as the
    // filter does it: the whole particle set at once.
    let mut group = c.benchmark_group("relation cost per 1000 particles");
    let points: Vec<Vec2> = (0..1000)
        .map(|i| {
            Vec2::new(
                -3.0 + 6.0 * (i % 40) as f64 / 40.0,
                -2.0 + 4.0 * (i / 40) as f64 / 25.0,
            )
        })
        .collect();
    let (xs, ys): (Vec<f64>, Vec<f64>) = points.iter().map(|p| (p.x, p.y)).unzip();
    let mut log_w = vec![0.0; points.len()];
    // A localized robot's own ball percept, its pose known to ~3 cm and ~1°.
    let seer = Pose2::new(0.2, 0.5, 0.35);
    let pose_cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(9e-4, 9e-4, 3e-4));
    let sm = SensorModel::default();
    let own = own_ball_relation(
        &seer,
        &pose_cov,
        &ball_percept(&seer, Vec2::new(1.8, 0.3)),
        &sm,
    );
    for (name, rel) in [("flag", &flag_rel), ("goal", &goal_rel), ("own ball", &own)] {
        group.bench_with_input(BenchmarkId::from_parameter(name), rel, |b, rel| {
            b.iter(|| {
                log_w.iter_mut().for_each(|w| *w = 0.0);
                rel.subtract_costs(&xs, &ys, &mut log_w);
                black_box(log_w[0])
            })
        });
    }
    group.finish();
}

fn mcl(c: &mut Criterion) {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let truth = Pose2::new(0.4, -0.3, 0.8);
    let g = &map.goals[0];
    let frame = Frame {
        sequence: 1,
        odometry: Odometry {
            dx: 0.01,
            dy: 0.0,
            dtheta: 0.01,
        },
        ball: Some(ball_percept(&truth, Vec2::new(1.0, 0.2))),
        flags: vec![flag(&map, &truth, 0), flag(&map, &truth, 2)],
        goals: vec![GoalPercept {
            goal: 0,
            left_post_bearing: Some(truth.bearing_to(g.left())),
            right_post_bearing: Some(truth.bearing_to(g.right())),
        }],
        ..Default::default()
    };
    let ball = BallEstimate {
        available: true,
        position: Vec2::new(1.0, 0.2),
        covariance: Matrix2::identity() * 0.003,
        modes: vec![BallMode {
            position: Vec2::new(1.0, 0.2),
            covariance: Matrix2::identity() * 0.003,
            weight: 1.0,
        }],
        ..BallEstimate::unavailable()
    };
    let ctx = FrameContext {
        map: &map,
        sensor_model: &sm,
        ball: &ball,
    };
    let start = PoseBelief::from_sigmas("start", truth, 0.1, 0.1).expect("valid sigmas");
    // Two flags, two goal posts (plus the inscribed angle) and the ball: with
    // the particle count fixed at 300 (the default: this localized robot leaves the
    // modeled ball out, `ball_max_sigma_vs_pose`), the ball always weighed, and with
    // KLD-sampling.
    for (name, params) in [
        ("300 particles", MclParams::default()),
        (
            "300 particles, ball always weighed",
            MclParams {
                ball_max_sigma_vs_pose: 0.0,
                ..MclParams::default()
            },
        ),
        (
            "KLD-sampled (eps 0.15, 100-300 particles)",
            MclParams {
                kld_epsilon: 0.15,
                ..MclParams::default()
            },
        ),
    ] {
        let mut mcl = Mcl::new(params, MotionNoise::default(), map.carpet, 1, Some(start));
        for _ in 0..100 {
            mcl.apply(&frame, &ctx);
        }
        let particles = mcl.sample_particles(usize::MAX).len();
        eprintln!("mcl {name}: {particles} particles after 100 frames");
        c.bench_function(
            &format!("mcl update, {name}, 4 landmark observations + ball"),
            |b| b.iter(|| mcl.apply(black_box(&frame), &ctx)),
        );
    }
}

/// One border-line update: odometry, two wall lines, EKF and the fixed-gain rule.
fn border_kalman(c: &mut Criterion) {
    let map = locus_field::presets::middle_size_2001();
    let sm = SensorModel::default();
    let truth = Pose2::new(3.0, 1.4, 0.6);
    let seen = |a: (f64, f64), b: (f64, f64)| LineSegment {
        start: truth.to_robot(Vec2::new(a.0, a.1)),
        end: truth.to_robot(Vec2::new(b.0, b.1)),
    };
    let frame = Frame {
        sequence: 1,
        odometry: Odometry {
            dx: 0.05,
            dy: 0.0,
            dtheta: 0.01,
        },
        border_lines: vec![seen((4.5, 0.8), (4.5, 2.0)), seen((3.6, 2.5), (4.3, 2.5))],
        ..Default::default()
    };
    let ball = BallEstimate::unavailable();
    let ctx = FrameContext {
        map: &map,
        sensor_model: &sm,
        ball: &ball,
    };
    for (name, update) in [
        ("ekf", BorderUpdate::Ekf),
        ("fixed gain", BorderUpdate::FixedGain),
    ] {
        let mut f = BorderKalman::new(
            &map,
            BorderKalmanParams::default(),
            update,
            MotionNoise::default(),
            Some(PoseBelief::from_sigmas("start", truth, 0.05, 0.05).expect("valid sigmas")),
        );
        c.bench_function(&format!("border update ({name}), two lines"), |b| {
            b.iter(|| {
                f.apply(black_box(&frame), &ctx);
                // Undo the motion so the filter stays where the lines are.
                f.reset(Some(
                    PoseBelief::from_sigmas("start", truth, 0.05, 0.05).expect("valid sigmas"),
                ));
            })
        });
    }
}

/// Three robots, each seeing the ball and one landmark in 30 images over a second,
/// standing (`walking = false`) or walking towards the ball 1 cm per image (no two
/// pool).
fn fix_robots(map: &locus_field::map::FieldMap, ball: Vec2, walking: bool) -> Vec<FixRobot> {
    let stands = [
        (Vec2::new(-0.8, 0.9), 0),
        (Vec2::new(1.8, 0.8), 3),
        (Vec2::new(-0.5, -1.2), 1),
    ];
    stands
        .iter()
        .map(|(at, landmark)| {
            let d = ball - at;
            let newest = Pose2::new(at.x, at.y, d.y.atan2(d.x));
            let images = (0..30u32)
                .map(|k| {
                    let step = if walking {
                        0.01 * f64::from(29 - k)
                    } else {
                        0.0
                    };
                    let back = newest.to_field(Vec2::new(-step, 0.0));
                    let pose = Pose2::new(back.x, back.y, newest.theta);
                    FixImage {
                        capture_us: u64::from(k) * 33_333,
                        // Where this image's pose stands in the newest one's frame.
                        offset: Pose2::new(-step, 0.0, 0.0),
                        ball: Some(ball_percept(&pose, ball)),
                        flags: vec![flag(map, &pose, *landmark)],
                        goals: vec![],
                    }
                })
                .collect();
            FixRobot {
                images,
                prior: None,
                start: None,
            }
        })
        .collect()
}

fn batch_fix(c: &mut Criterion) {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let ball = Vec2::new(0.7, -0.4);
    let decel = BallModelParams::default().deceleration_mps2;
    // The carpet search runs while no robot in the fix knows where it stands (no pose
    // prior, one landmark per image), at most once a second per field.
    let problem = |robots: &[FixRobot]| {
        FixProblem::new(
            &map,
            &sm,
            BatchFixParams::default(),
            black_box(robots),
            29 * 33_333,
            decel,
        )
    };
    let robots = fix_robots(&map, ball, true);
    c.bench_function("ball batch fix search, 3 walking robots x 30 images", |b| {
        b.iter(|| {
            black_box(
                problem(&robots).search(&map.carpet, BallModelParams::default().mode_radius_m),
            )
        });
    });
    for (name, walking) in [("standing", false), ("walking", true)] {
        let robots = fix_robots(&map, ball, walking);
        c.bench_function(
            &format!("ball batch fix, 3 {name} robots x 30 images"),
            |b| {
                b.iter(|| {
                    black_box(problem(&robots).solve(ball + Vec2::new(0.1, 0.05), Vec2::zeros()))
                });
            },
        );
    }
}

criterion_group! {
    name = benches;
    // Numbers only: the HTML plots need fonts a bare machine may lack.
    config = Criterion::default().without_plots();
    targets = ball_model, mcl, border_kalman, batch_fix
}
criterion_main!(benches);
