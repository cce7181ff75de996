//! Unit tests of the batch fix: known geometry, exact and noisy images.

use super::*;
use locus_field::observation::goal_post_bearings;
use locus_field::presets::four_legged_2005;

/// A robot at `at` facing `target`.
fn facing(at: Vec2, target: Vec2) -> Pose2 {
    let d = target - at;
    Pose2::new(at.x, at.y, d.y.atan2(d.x))
}

/// The exact image of the ball and of beacon `flag` (or goal `goal`) from `pose`.
fn image(
    map: &FieldMap,
    pose: &Pose2,
    ball: Vec2,
    flag: Option<usize>,
    goal: Option<usize>,
) -> FixImage {
    let (bearing, distance) = pose.observe(ball);
    FixImage {
        capture_us: 0,
        offset: Pose2::default(),
        ball: Some(BallPercept {
            bearing,
            distance,
            width_derived: false,
        }),
        flags: flag
            .and_then(|i| FlagPercept::seen_from(map, pose, i))
            .into_iter()
            .collect(),
        goals: goal
            .map(|g| {
                let (l, r) = goal_post_bearings(pose, &map.goals[g]);
                GoalPercept {
                    goal: g,
                    left_post_bearing: Some(l),
                    right_post_bearing: Some(r),
                }
            })
            .into_iter()
            .collect(),
    }
}

#[test]
fn the_rows_derivatives_are_the_residuals_slopes() {
    // Every kind of row (ball, beacon edges and centre with its distance, goal
    // posts, a prior), images taken from odometry offsets, the last two from one
    // place (a pool), a rolling ball: each derivative column matches the central
    // difference of the residuals.
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let pose = Pose2::new(-0.4, 0.6, -0.7);
    let ball = Vec2::new(0.5, -0.3);
    let mut images = Vec::new();
    for k in 0..4u32 {
        let place = f64::from(k.min(2));
        let offset = Pose2::new(-0.05 * place, 0.02 * place, 0.1 * place);
        let from = pose.moved(&locus_field::geometry::Odometry {
            dx: offset.x,
            dy: offset.y,
            dtheta: offset.theta,
        });
        let mut im = image(&map, &from, ball, Some(k.min(2) as usize % 2), Some(1));
        im.capture_us = u64::from(k) * 40_000;
        im.offset = offset;
        if k == 1 {
            im.flags[0].width_derived = false;
        }
        images.push(im);
    }
    let robots = [FixRobot {
        images,
        prior: Some((
            pose,
            Matrix3::from_diagonal(&nalgebra::Vector3::new(0.01, 0.02, 0.03)),
        )),
        start: None,
    }];
    let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, 200_000, 0.4);
    let pools: Vec<usize> = problem.robots[0]
        .images
        .iter()
        .map(|im| im.times.len())
        .collect();
    assert_eq!(pools, [0, 0, 2], "the last two images pooled");
    // Rolling over the whole window, and kicked 0.1 s back: the images at −0.2
    // and −0.16 s see where the kick found it, the pool of −0.12 and −0.08 s spans
    // the kick.
    for motion in [Motion::Rolling, Motion::KickedBefore(0.1)] {
        let path = BallPath {
            stop: ball + Vec2::new(0.1, 0.05),
            heading: 0.4,
            stop_in_s: 0.5,
            deceleration: 0.4,
            motion,
        };
        let at = Pose2::new(pose.x + 0.03, pose.y - 0.02, pose.theta + 0.05);
        let mut scratch = Scratch::default();
        let rows = |path: &BallPath, at: &Pose2, scratch: &mut Scratch| {
            let mut out = Vec::new();
            problem.robot_rows(0, at, path, Selection::STEP, scratch, &mut out);
            out
        };
        let base = rows(&path, &at, &mut scratch);
        assert!(base.len() > 20, "{}", base.len());
        let h = 1e-6;
        for k in 0..RESIDUAL {
            let bumped = |sign: f64, scratch: &mut Scratch| {
                let (mut q, mut p) = (path, at);
                let d = sign * h;
                match k {
                    0 => q.stop.x += d,
                    1 => q.stop.y += d,
                    2 => q.heading += d,
                    3 => q.stop_in_s += d,
                    4 => p.x += d,
                    5 => p.y += d,
                    _ => p.theta += d,
                }
                rows(&q, &p, scratch)
            };
            let (plus, minus) = (bumped(1.0, &mut scratch), bumped(-1.0, &mut scratch));
            for (i, row) in base.iter().enumerate() {
                let slope = (plus[i][RESIDUAL] - minus[i][RESIDUAL]) / (2.0 * h);
                assert!(
                    (row[k] - slope).abs() <= 1e-4 * slope.abs().max(1.0),
                    "row {i} column {k}: {} against {slope}",
                    row[k]
                );
            }
        }
    }
}

#[test]
fn exact_images_give_the_true_ball_and_poses() {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let ball = Vec2::new(0.7, -0.4);
    // Three robots that do not know where they stand, each facing the ball and
    // seeing one landmark: two beacons and a goal.
    let poses = [
        (Pose2::new(-0.8, 0.9, 0.0), Some(0), None),
        (Pose2::new(1.8, 0.8, 0.0), Some(3), None),
        (Pose2::new(-0.5, -1.2, 0.0), None, Some(1)),
    ];
    let robots: Vec<FixRobot> = poses
        .iter()
        .map(|(p, flag, goal)| {
            let p = facing(p.position(), ball);
            FixRobot {
                images: vec![image(&map, &p, ball, *flag, *goal); 5],
                prior: None,
                start: None,
            }
        })
        .collect();
    for (i, r) in robots.iter().enumerate() {
        assert!(
            !r.images[0].flags.is_empty() || !r.images[0].goals.is_empty(),
            "robot {i} sees its landmark"
        );
    }
    let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, 0, 0.4);
    let fix = problem
        .solve(ball + Vec2::new(0.25, 0.2), Vec2::zeros())
        .expect("a fix");
    assert!((fix.position - ball).norm() < 1e-3, "{fix:?}");
    assert!(fix.chi2 < 1e-4, "{fix:?}");
    for (k, (p, _, _)) in poses.iter().enumerate() {
        assert!(
            (fix.poses[k].position() - p.position()).norm() < 5e-3,
            "{k}: {:?}",
            fix.poses[k]
        );
    }
    // The covariance: positive definite, a few cm for these σ.
    let sigma = fix.covariance.trace().sqrt();
    assert!(sigma > 0.005 && sigma < 0.3, "{fix:?}");
}

#[test]
fn a_robot_with_two_landmarks_in_one_image_knows_where_it_stands() {
    // One robot sees the ball and a beacon; the other the ball, a beacon and
    // then also a goal with both posts: only the image with two landmarks pins it.
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let ball = Vec2::new(-0.6, 0.3);
    let pose = |x: f64, y: f64| facing(Vec2::new(x, y), ball);
    let one = image(&map, &pose(-0.2, -0.6), ball, Some(1), None);
    let robot = |images: Vec<FixImage>| FixRobot {
        images,
        prior: None,
        start: None,
    };
    let problem = |second: Vec<FixImage>| {
        FixProblem::new(
            &map,
            &sm,
            BatchFixParams::default(),
            &[robot(vec![one.clone()]), robot(second)],
            0,
            0.4,
        )
    };
    let p = pose(0.5, 0.2);
    let beacon = image(&map, &p, ball, Some(3), None);
    let with_goal = image(&map, &p, ball, Some(3), Some(0));
    assert_eq!((beacon.flags.len(), with_goal.goals.len()), (1, 1));
    assert!(problem(vec![beacon.clone(), beacon.clone()]).none_pinned());
    assert!(!problem(vec![beacon, with_goal.clone()]).none_pinned());
    // One post of the goal is a bearing, not a landmark that pins.
    let mut one_post = with_goal;
    one_post.goals[0].right_post_bearing = None;
    assert!(problem(vec![one_post]).none_pinned());
}

#[test]
fn a_search_on_every_kth_image_of_walking_robots_finds_both_crossings() {
    // The two loci of the test below, from robots that walk towards the ball
    // (30 images each, 2 cm apart, no two alike): the search solves on five of
    // each robot's images and still has a minimum at both crossings — exact
    // images, so exactly there.
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let ball = Vec2::new(-0.6, 0.3);
    let mirror = Vec2::new(-2.1, 0.3);
    let robots: Vec<FixRobot> = [(Vec2::new(-0.2, -0.9), 1), (Vec2::new(-0.3, 1.4), 3)]
        .iter()
        .map(|(at, flag)| {
            let newest = facing(*at, ball);
            let images = (0..30u32)
                .map(|k| {
                    let back = 0.02 * f64::from(29 - k);
                    let p = newest.moved(&locus_field::geometry::Odometry {
                        dx: -back,
                        dy: 0.0,
                        dtheta: 0.0,
                    });
                    let mut im = image(&map, &p, ball, Some(*flag), None);
                    im.capture_us = u64::from(k) * 33_333;
                    im.offset = Pose2::new(-back, 0.0, 0.0);
                    assert_eq!(im.flags.len(), 1, "the robot at {p:?} sees its beacon");
                    im
                })
                .collect();
            FixRobot {
                images,
                prior: None,
                start: None,
            }
        })
        .collect();
    let problem = FixProblem::new(
        &map,
        &sm,
        BatchFixParams::default(),
        &robots,
        29 * 33_333,
        0.4,
    );
    let minima = problem.search(&map.carpet, 0.3);
    for p in [ball, mirror] {
        assert!(
            minima.iter().any(|f| (f.position - p).norm() < 0.01),
            "no minimum at {p:?}: {minima:?}"
        );
    }
}

#[test]
fn the_search_finds_both_crossings_of_two_loci_with_like_evidence() {
    // Two robots that do not know where they stand, each seeing the ball and one
    // beacon: each puts the ball on a circle about its beacon, and the circles
    // about the two beacons on x = −1.35 cross at the ball and at its mirror
    // image across that line.
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let ball = Vec2::new(-0.6, 0.3);
    let mirror = Vec2::new(-2.1, 0.3);
    let robots: Vec<FixRobot> = [
        (Pose2::new(-0.2, -0.6, 0.0), 1),
        (Pose2::new(-0.3, 1.2, 0.0), 3),
    ]
    .iter()
    .map(|(p, flag)| {
        let p = facing(p.position(), ball);
        let im = image(&map, &p, ball, Some(*flag), None);
        assert_eq!(im.flags.len(), 1, "the robot at {p:?} sees its beacon");
        FixRobot {
            images: vec![im; 5],
            prior: None,
            start: None,
        }
    })
    .collect();
    let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, 0, 0.4);
    assert!(problem.none_pinned());
    let minima = problem.search(&map.carpet, 0.3);
    let at = |p: Vec2| {
        minima
            .iter()
            .find(|f| (f.position - p).norm() < 0.01)
            .unwrap_or_else(|| panic!("no minimum at {p:?}: {minima:?}"))
    };
    let (a, b) = (at(ball), at(mirror));
    assert!(a.chi2 < 1e-4 && b.chi2 < 1e-4, "{a:?} {b:?}");
    // The loci cross at the same angle at both: neither is much more likely.
    assert!((a.log_evidence - b.log_evidence).abs() < 1.0, "{a:?} {b:?}");
}

#[test]
fn a_rolling_ball_is_fixed_where_it_is_now_and_a_still_one_where_it_lies() {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let decel = 0.4;
    // Two robots that know where they stand see the ball and a beacon every
    // 1/30 s for 0.6 s: once lying at p0, once rolling from it at 0.8 m/s and
    // braking.
    let p0 = Vec2::new(-0.6, 0.2);
    let u = Vec2::new(0.8, 0.3);
    let rolled = |t: f64| p0 + u * t - u / u.norm() * (0.5 * decel * t * t);
    let poses = [
        (Pose2::new(-1.5, 1.2, -0.6), 0),
        (Pose2::new(0.9, -1.1, 2.4), 3),
    ];
    let frames = 18u32;
    let end = f64::from(frames - 1) / 30.0;
    let scene = |rolling: bool| -> Vec<FixRobot> {
        let ball = |t: f64| if rolling { rolled(t) } else { p0 };
        localized_scene(&map, &poses, &ball, frames, None)
    };
    let now = (end * 1e6) as u64;
    let params = BatchFixParams::default();
    // The filter's velocity, a little off.
    let velocity = u - u / u.norm() * (decel * end) + Vec2::new(0.05, -0.05);
    let rolling = scene(true);
    let fix = FixProblem::new(&map, &sm, params, &rolling, now, decel)
        .solve(rolled(end) + Vec2::new(0.1, -0.1), velocity)
        .expect("a fix");
    assert!((fix.position - rolled(end)).norm() < 3e-3, "{fix:?}");
    assert!(fix.chi2 / (fix.dof as f64) < 0.01, "{fix:?}");
    // Held still, the rolling ball's images do not fit.
    let problem = FixProblem::new(&map, &sm, params, &rolling, now, decel);
    let still_fit = problem
        .solve_with(rolled(end), Vec2::zeros(), Motion::Still, None)
        .expect("a fix");
    assert!(
        still_fit.chi2 / (still_fit.dof as f64) > params.max_chi2_per_dof,
        "{still_fit:?}"
    );
    // The ball lying still, the filter's velocity noisy: the fix stays at the ball.
    let still = scene(false);
    let fix = FixProblem::new(&map, &sm, params, &still, now, decel)
        .solve(p0 + Vec2::new(0.1, 0.1), Vec2::new(0.1, -0.05))
        .expect("a fix");
    assert!((fix.position - p0).norm() < 1e-3, "{fix:?}");
}

/// The two robots (pose, beacon) of the kick tests.
const KICK_ROBOTS: [(Pose2, usize); 2] = [
    (
        Pose2 {
            x: -1.6,
            y: -1.0,
            theta: 0.5,
        },
        1,
    ),
    (
        Pose2 {
            x: 1.4,
            y: 1.1,
            theta: -2.6,
        },
        2,
    ),
];

/// Localized robots' images every 1/30 s for `frames` frames of the ball at
/// `ball(t)` and a beacon each (`robots`: pose and beacon), exact or with the
/// sensor model's noise on every bearing and distance (`noise`: the model and a
/// seed): what a fix of one window sees.
fn localized_scene(
    map: &FieldMap,
    robots: &[(Pose2, usize)],
    ball: &dyn Fn(f64) -> Vec2,
    frames: u32,
    noise: Option<(&SensorModel, u64)>,
) -> Vec<FixRobot> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand::rngs::StdRng::seed_from_u64(noise.map_or(0, |(_, seed)| seed));
    let unit = Normal::new(0.0, 1.0).expect("a unit normal");
    robots
        .iter()
        .map(|(pose, flag)| FixRobot {
            images: (0..frames)
                .map(|k| {
                    let t = f64::from(k) / 30.0;
                    let mut im = image(map, pose, ball(t), Some(*flag), None);
                    im.capture_us = (t * 1e6) as u64;
                    if let Some((sm, _)) = noise {
                        let mut n = || unit.sample(&mut rng);
                        if let Some(b) = &mut im.ball {
                            b.bearing += sm.ball.angle_sigma_rad * n();
                            b.distance += sm.ball_distance_sigma(b.distance, false) * n();
                        }
                        for f in &mut im.flags {
                            let e = sm.edge_sigma();
                            f.left_bearing += e * n();
                            f.right_bearing += e * n();
                            f.distance += sm.flag.distance_sigma(f.distance) * n();
                        }
                    }
                    im
                })
                .collect(),
            prior: Some((*pose, Matrix3::from_diagonal_element(0.05f64.powi(2)))),
            start: None,
        })
        .collect()
}

#[test]
fn kicks_are_told_from_noise_over_twenty_windows() {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let decel = 0.4;
    let params = BatchFixParams::default();
    let frames = 30u32;
    let end = f64::from(frames - 1) / 30.0;
    let now = (end * 1e6) as u64;
    let p0 = Vec2::new(0.3, -0.4);
    // A still ball: the fix stays still in (nearly) every window.
    let mut kicked = 0;
    for seed in 0..20 {
        let robots = localized_scene(&map, &KICK_ROBOTS, &|_| p0, frames, Some((&sm, seed)));
        let fix = FixProblem::new(&map, &sm, params, &robots, now, decel)
            .solve(p0, Vec2::zeros())
            .expect("a fix");
        kicked += usize::from(fix.path().kicked_from().is_some());
    }
    assert!(
        kicked <= 1,
        "a still ball taken for kicked in {kicked} of 20 windows"
    );
    // Kicked 0.47 s before the newest image at 0.9 m/s: found, and nearer the
    // ball than the still fix, in (nearly) every window, and by the median much
    // nearer.
    let u = Vec2::new(-0.5, 0.75);
    let kick_s = end - 0.47;
    let at = |t: f64| {
        let r = (t - kick_s).max(0.0);
        p0 + u * r - u / u.norm() * (0.5 * decel * r * r)
    };
    let (mut found, mut errors, mut still_errors) = (0, Vec::new(), Vec::new());
    for seed in 0..20 {
        let robots = localized_scene(&map, &KICK_ROBOTS, &at, frames, Some((&sm, 100 + seed)));
        let problem = FixProblem::new(&map, &sm, params, &robots, now, decel);
        let fix = problem.solve(p0, Vec2::zeros()).expect("a fix");
        let still = problem
            .solve_with(p0, Vec2::zeros(), Motion::Still, None)
            .expect("a still fix");
        let error = (fix.position - at(end)).norm();
        let still_error = (still.position - at(end)).norm();
        still_errors.push(still_error);
        errors.push(error);
        found += usize::from(fix.path().kicked_from().is_some() && error < still_error);
    }
    assert!(found >= 18, "kicks found in {found} of 20");
    // The images after the kick pin its direction only so far (σ of a bearing
    // 2 m away, over half a second): the fix is about half as far as the still
    // one.
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (kicked_median, still_median) = (median(&mut errors), median(&mut still_errors));
    assert!(
        kicked_median <= 0.6 * still_median,
        "median {kicked_median:.3} m against the still fix's {still_median:.3} m"
    );
}

#[test]
fn a_ball_kicked_within_the_window_is_fixed_where_it_rolled_to() {
    let map = four_legged_2005();
    let sm = SensorModel::default();
    let decel = 0.4;
    // Two localized robots see the ball and a beacon every 1/30 s for 0.9 s: it
    // lies at p0 until 0.43 s (0.47 s before the newest image, between the kick
    // times tried), then rolls off at 0.9 m/s. The filter still has it at p0.
    let p0 = Vec2::new(0.3, -0.4);
    let u = Vec2::new(-0.5, 0.75);
    let kick_s = 0.9 - 0.47;
    let at = |t: f64| {
        let r = (t - kick_s).max(0.0);
        p0 + u * r - u / u.norm() * (0.5 * decel * r * r)
    };
    let frames = 28u32;
    let end = f64::from(frames - 1) / 30.0;
    let robots = localized_scene(&map, &KICK_ROBOTS, &at, frames, None);
    let now = (end * 1e6) as u64;
    let problem = FixProblem::new(&map, &sm, BatchFixParams::default(), &robots, now, decel);
    let fix = problem.solve(p0, Vec2::zeros()).expect("a fix");
    let truth = at(end);
    // Exact images, but χ² has a kink at every image, so the parabola steps place
    // the kick only near its time (0.47 s: 0.473 found, 3 mm off at the end).
    // The standing robots' images are pooled, each pool predicted as the mean
    // of its images' predictions: one pool spans the kick, and predicted at its
    // mean time the fit was 1.4 cm off with χ² 57 over 36 dof.
    assert!(
        (fix.position - truth).norm() < 0.01,
        "{fix:?} truth {truth:?}"
    );
    assert!(fix.chi2 < 0.5 * fix.dof as f64, "{fix:?}");
    let from = fix.path().kicked_from().expect("a kicked fix");
    assert!(
        (from - p0).norm() < 0.03,
        "kicked from {from:?}, not {p0:?}"
    );
    // Neither a still ball nor one rolling over the whole window fits.
    for motion in [Motion::Still, Motion::Rolling] {
        let f = problem
            .solve_with(p0, Vec2::zeros(), motion, None)
            .expect("a fix");
        assert!(f.chi2 - fix.chi2 > KICK_CHI2, "{motion:?}: {f:?}");
    }
}
