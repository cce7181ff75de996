//! `locus render` and `locus lines`: what the border-line camera sees, and what the
//! extractor makes of a picture.

use anyhow::Context;
use locus_client::LocusClient;
use locus_client::frames::Pose;
use locus_client::lines::{Camera, ClassImage, ExtractParams, Extractor, Scene};
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::path::Path;

/// The camera model: defaults, or a TOML file with the fields of `Camera`.
pub fn camera(file: Option<&Path>) -> anyhow::Result<Camera> {
    let Some(path) = file else {
        return Ok(Camera::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cam: Camera =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    anyhow::ensure!(
        cam.width >= 16 && cam.height >= 16 && cam.focal_px > 0.0 && cam.height_m > 0.0,
        "{}: width/height must be at least 16 px, focal_px and height_m > 0",
        path.display()
    );
    Ok(cam)
}

/// Renders the view from `pose` on the server's field `field_id` into `out`.
pub async fn render(
    client: &mut LocusClient,
    field_id: &str,
    pose: Pose,
    noise: f64,
    seed: u64,
    cam: Camera,
    out: &Path,
) -> anyhow::Result<()> {
    anyhow::ensure!((0.0..=1.0).contains(&noise), "--noise must be in [0, 1]");
    let field = client.get_field(field_id).await?;
    let map = field.map.context("server sent no map")?;
    anyhow::ensure!(
        !map.walls.is_empty(),
        "field {field_id} has no walls (create one with --preset middle-size-2001)"
    );
    let img = Scene::from_map(&map).render(&cam, &pose, noise, &mut StdRng::seed_from_u64(seed));
    img.save(out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {} ({}×{} px)", out.display(), cam.height, cam.width);
    Ok(())
}

/// Extracts the border lines of a classified picture and prints them.
pub fn lines(path: &Path, cam: Camera, json: bool) -> anyhow::Result<()> {
    let img = ClassImage::load(path).with_context(|| format!("reading {}", path.display()))?;
    anyhow::ensure!(
        img.width == cam.width && img.height == cam.height,
        "{}: {}×{} px, the camera model expects {}×{} (width × height as drawn)",
        path.display(),
        img.height,
        img.width,
        cam.height,
        cam.width
    );
    let e = Extractor::new(cam, ExtractParams::default()).extract(&img);
    if json {
        let segments: Vec<_> = e
            .segments
            .iter()
            .map(|s| {
                serde_json::json!({
                    "start": [s.start.0, s.start.1],
                    "end": [s.end.0, s.end.1],
                    "distance_m": s.distance(),
                    "normal_bearing_rad": s.normal_bearing(),
                    "points": s.points,
                })
            })
            .collect();
        let rejected: Vec<_> = e
            .rejected
            .iter()
            .map(|(s, why)| serde_json::json!({"distance_m": s.distance(), "points": s.points, "rule": format!("{why:?}")}))
            .collect();
        let goal = e.goal.map(
            |g| serde_json::json!({"colour": format!("{:?}", g.class), "bearing_rad": g.bearing}),
        );
        println!(
            "{}",
            serde_json::json!({"points": e.points, "segments": segments, "rejected": rejected, "goal": goal})
        );
        return Ok(());
    }
    println!("{} border points", e.points);
    for s in &e.segments {
        println!(
            "segment ({:+.3}, {:+.3}) → ({:+.3}, {:+.3}) m: wall {:.3} m away, normal at {:+.2}°, {} points",
            s.start.0,
            s.start.1,
            s.end.0,
            s.end.1,
            s.distance(),
            s.normal_bearing().to_degrees(),
            s.points
        );
    }
    for (s, why) in &e.rejected {
        println!(
            "rejected ({why:?}): wall {:.3} m away, {} points",
            s.distance(),
            s.points
        );
    }
    match e.goal {
        Some(g) => println!(
            "goal {:?} at bearing {:+.2}°",
            g.class,
            g.bearing.to_degrees()
        ),
        None => println!("no goal"),
    }
    Ok(())
}
