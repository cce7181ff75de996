//! Border-line extraction of one rendered 320 × 240 image (two walls in view, wall
//! writing, 2 % pixel noise).

use criterion::{Criterion, criterion_group, criterion_main};
use locus_client::frames::Pose;
use locus_client::lines::{Camera, ExtractParams, Extractor, Scene};
use locus_client::proto;
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::hint::black_box;

fn walled() -> proto::FieldMap {
    let wall = |a: (f64, f64), b: (f64, f64)| proto::Wall {
        start: Some(proto::Vec2 { x: a.0, y: a.1 }),
        end: Some(proto::Vec2 { x: b.0, y: b.1 }),
        height: 0.5,
        color: proto::Color::White as i32,
    };
    proto::FieldMap {
        carpet: Some(proto::Rect {
            x_min: -4.5,
            x_max: 4.5,
            y_min: -2.5,
            y_max: 2.5,
        }),
        walls: vec![
            wall((-4.5, -2.5), (4.5, -2.5)),
            wall((4.5, -2.5), (4.5, 2.5)),
            wall((4.5, 2.5), (-4.5, 2.5)),
            wall((-4.5, 2.5), (-4.5, -2.5)),
        ],
        ..Default::default()
    }
}

fn extraction(c: &mut Criterion) {
    let cam = Camera::default();
    let pose = Pose {
        x: 2.6,
        y: 0.9,
        theta: 0.75,
    };
    let img = Scene::from_map(&walled()).render(&cam, &pose, 0.02, &mut StdRng::seed_from_u64(1));
    let extractor = Extractor::new(cam, ExtractParams::default());
    assert_eq!(extractor.extract(&img).segments.len(), 2);
    c.bench_function("border-line extraction, 320x240, two walls", |b| {
        b.iter(|| black_box(extractor.extract(black_box(&img))))
    });
}

criterion_group!(benches, extraction);
criterion_main!(benches);
