//! Border-line extraction of one rendered 320 × 240 image (two walls in view, wall
//! writing, 2 % pixel noise).

use criterion::{Criterion, criterion_group, criterion_main};
use locus_client::frames::Pose;
use locus_client::lines::{Camera, ExtractParams, Extractor, Scene, walled_field};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::hint::black_box;

fn extraction(c: &mut Criterion) {
    let cam = Camera::default();
    let pose = Pose {
        x: 2.6,
        y: 0.9,
        theta: 0.75,
    };
    let img = Scene::from_map(&walled_field(4.5, 2.5, None)).render(
        &cam,
        &pose,
        0.02,
        &mut StdRng::seed_from_u64(1),
    );
    let extractor = Extractor::new(cam, ExtractParams::default());
    assert_eq!(extractor.extract(&img).segments.len(), 2);
    c.bench_function("border-line extraction, 320x240, two walls", |b| {
        b.iter(|| black_box(extractor.extract(black_box(&img))))
    });
}

criterion_group! {
    name = benches;
    // Numbers only: the HTML plots need fonts a bare machine may lack.
    config = Criterion::default().without_plots();
    targets = extraction
}
criterion_main!(benches);
