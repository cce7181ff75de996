//! Border-line extraction on rendered images from known poses on the walled field.

use locus_client::frames::Pose;
use locus_client::lines::{
    Camera, ExtractParams, Extractor, Rejection, Scene, Segment, walled_field,
};
use locus_client::proto;
use rand::SeedableRng;
use rand::rngs::StdRng;

const XMAX: f64 = 4.5;
const YMAX: f64 = 2.5;

fn map() -> proto::FieldMap {
    walled_field(XMAX, YMAX, Some(1.0))
}

/// The four wall lines as (field normal angle pointing at the wall, offset).
const WALLS: [(f64, f64); 4] = [
    (0.0, XMAX),
    (std::f64::consts::FRAC_PI_2, YMAX),
    (std::f64::consts::PI, XMAX),
    (-std::f64::consts::FRAC_PI_2, YMAX),
];

fn wrap(a: f64) -> f64 {
    locus_client::frames::normalize_angle(a)
}

/// (distance error, normal-bearing error) of a segment against the nearest wall.
fn error_against_truth(pose: &Pose, s: &Segment) -> (f64, f64, usize) {
    let mut best = (f64::INFINITY, f64::INFINITY, 0);
    for (k, &(phi, c)) in WALLS.iter().enumerate() {
        let true_d = c - (pose.x * phi.cos() + pose.y * phi.sin());
        let true_bearing = wrap(phi - pose.theta);
        let db = wrap(s.normal_bearing() - true_bearing).abs();
        if db < best.1 {
            best = ((s.distance() - true_d).abs(), db, k);
        }
    }
    best
}

fn extract(pose: Pose, noise: f64, seed: u64, scene: &Scene) -> locus_client::lines::Extraction {
    let cam = Camera::default();
    let img = scene.render(&cam, &pose, noise, &mut StdRng::seed_from_u64(seed));
    Extractor::new(cam, ExtractParams::default()).extract(&img)
}

#[test]
fn every_wall_in_view_gives_a_segment_within_3cm_and_1deg() {
    let scene = Scene::from_map(&map());
    // (pose, walls in view).
    let cases = [
        (
            Pose {
                x: 2.5,
                y: 0.3,
                theta: 0.1,
            },
            1,
        ),
        (
            Pose {
                x: 1.0,
                y: 0.8,
                theta: 1.5,
            },
            1,
        ),
        (
            Pose {
                x: -2.0,
                y: -1.0,
                theta: -1.7,
            },
            1,
        ),
        (
            Pose {
                x: 2.6,
                y: 0.9,
                theta: 0.75,
            },
            2,
        ),
        (
            Pose {
                x: -2.7,
                y: -0.8,
                theta: -2.4,
            },
            2,
        ),
        (
            Pose {
                x: 0.0,
                y: 0.5,
                theta: 2.0,
            },
            1,
        ),
    ];
    for (i, (pose, walls)) in cases.iter().enumerate() {
        let e = extract(*pose, 0.02, i as u64, &scene);
        println!(
            "pose {pose:?}: {} points, {} segments, rejected {:?}",
            e.points,
            e.segments.len(),
            e.rejected.iter().map(|r| r.1).collect::<Vec<_>>()
        );
        assert_eq!(e.segments.len(), *walls, "pose {pose:?}: {:?}", e.segments);
        let mut seen = Vec::new();
        for s in &e.segments {
            let (dd, db, k) = error_against_truth(pose, s);
            println!(
                "  wall {k}: distance {:.3} m off, bearing {:.2}° off ({} points, {:.2} m long)",
                dd,
                db.to_degrees(),
                s.points,
                s.length()
            );
            assert!(dd <= 0.03, "pose {pose:?} wall {k}: distance {dd:.3} m off");
            assert!(
                db <= 1f64.to_radians(),
                "pose {pose:?} wall {k}: {:.2}° off",
                db.to_degrees()
            );
            assert!(!seen.contains(&k), "two segments on wall {k}");
            seen.push(k);
        }
    }
}

#[test]
fn writing_on_the_walls_makes_no_false_segment() {
    let plain = Scene::from_map(&map()).without_writing();
    let mut dense = Scene::from_map(&map());
    // Letters all along the left side wall (index 1), down to 4 cm above the floor.
    let letters = (0..70)
        .map(|i| locus_client::lines::render::Writing {
            from: 0.05 + i as f64 * 0.125,
            to: 0.12 + i as f64 * 0.125,
            z_low: 0.04,
            z_high: 0.42,
        })
        .collect();
    dense.set_writing(1, letters);
    let pose = Pose {
        x: 0.5,
        y: 0.6,
        theta: 1.3,
    };
    let a = extract(pose, 0.02, 5, &plain);
    let b = extract(pose, 0.02, 5, &dense);
    assert_eq!(a.segments.len(), 1);
    assert_eq!(b.segments.len(), 1, "{:?}", b.segments);
    let (dd, db, k) = error_against_truth(&pose, &b.segments[0]);
    assert_eq!(k, 1);
    assert!(dd <= 0.03 && db <= 1f64.to_radians(), "{dd} {db}");
    assert!((a.segments[0].distance() - b.segments[0].distance()).abs() < 0.01);
}

#[test]
fn three_walls_or_none_leave_no_segment() {
    // Three walls framed together (a 2 × 2 m room seen through a wide lens): the rule
    // drops all three.
    let room = Scene::from_map(&room(2.0, 2.0));
    let cam = Camera {
        focal_px: 150.0,
        k1: 0.0,
        ..Camera::default()
    };
    let pose = Pose {
        x: -0.6,
        y: -0.6,
        theta: 1.1781,
    };
    let img = room.render(&cam, &pose, 0.02, &mut StdRng::seed_from_u64(3));
    let e = Extractor::new(cam, ExtractParams::default()).extract(&img);
    assert!(e.segments.is_empty(), "{:?}", e.segments);
    let three: Vec<_> = e
        .rejected
        .iter()
        .filter(|r| r.1 == Rejection::ThreeOrMore)
        .collect();
    assert_eq!(three.len(), 3, "{:?}", e.rejected);
    // They are the three walls in front: 0.4 m to the left wall, 1.6 m to the others.
    let mut d: Vec<f64> = three.iter().map(|r| r.0.distance()).collect();
    d.sort_by(f64::total_cmp);
    assert!(
        (d[0] - 0.4).abs() < 0.03 && (d[1] - 1.6).abs() < 0.05 && (d[2] - 1.6).abs() < 0.05,
        "{d:?}"
    );

    // No wall within range: looking down the field from its centre.
    let e = extract(
        Pose {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        },
        0.02,
        4,
        &Scene::from_map(&map()),
    );
    assert!(e.segments.is_empty(), "{:?}", e.segments);
    // Looking at the carpet only (standing close to the wall, facing away from it).
    let e = extract(
        Pose {
            x: 4.3,
            y: 0.0,
            theta: std::f64::consts::PI,
        },
        0.02,
        4,
        &Scene::from_map(&map()),
    );
    assert!(e.segments.is_empty(), "{:?}", e.segments);
}

#[test]
fn a_goal_in_view_gives_its_colour_and_bearing() {
    let scene = Scene::from_map(&map());
    let pose = Pose {
        x: 0.3,
        y: 0.2,
        theta: 0.05,
    };
    let e = extract(pose, 0.02, 9, &scene);
    let g = e.goal.expect("blue goal in view");
    assert_eq!(g.class, locus_client::lines::Class::Blue);
    // The middle of the mouth as the robot sees it: halfway between the posts.
    let post = |y: f64| wrap((y - pose.y).atan2(XMAX - pose.x) - pose.theta);
    let truth = 0.5 * (post(1.0) + post(-1.0));
    assert!((g.bearing - truth).abs() < 0.03, "{} vs {truth}", g.bearing);
}

/// A room of `length` × `width` m without goals.
fn room(length: f64, width: f64) -> proto::FieldMap {
    walled_field(length / 2.0, width / 2.0, None)
}
