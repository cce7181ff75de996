//! Plots of error and entropy over time (PNG and SVG), the compared methods side by
//! side as in the paper's Fig. 6 and Fig. 8.

use super::report::Report;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, see assets/DejaVuSans-LICENSE.txt), so plots
/// need no system fonts.
const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Only fails on a malformed font file, which the tests would show.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// What a plot shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Subject {
    Ball,
    /// One robot (index into the report's robots).
    Robot(usize),
    /// Every robot.
    Robots,
}

type Line = (String, Vec<(f64, f64)>);

/// (error lines, entropy lines) of the subject, one per method (and robot).
fn lines(r: &Report, subject: Subject) -> (Vec<Line>, Vec<Line>) {
    let (mut err, mut ent) = (Vec::new(), Vec::new());
    for s in &r.series {
        match subject {
            Subject::Ball => {
                err.push((
                    s.method.clone(),
                    s.ball.iter().map(|b| (b.0, b.1)).collect(),
                ));
                ent.push((
                    s.method.clone(),
                    s.ball.iter().map(|b| (b.0, b.2)).collect(),
                ));
            }
            Subject::Robot(_) | Subject::Robots => {
                for (k, (id, rows)) in s.robots.iter().enumerate() {
                    if matches!(subject, Subject::Robot(i) if i != k) {
                        continue;
                    }
                    let name = if r.series.len() > 1 {
                        format!("{} {id}", s.method)
                    } else {
                        id.clone()
                    };
                    err.push((name.clone(), rows.iter().map(|x| (x.0, x.1)).collect()));
                    ent.push((name, rows.iter().map(|x| (x.0, x.3)).collect()));
                }
            }
        }
    }
    (err, ent)
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    data: &[Line],
) -> Result<(), String> {
    let x_max = data
        .iter()
        .flat_map(|l| l.1.iter().map(|p| p.0))
        .fold(0.1f64, f64::max);
    let y_max = data
        .iter()
        .flat_map(|l| l.1.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold(0.01f64, f64::max)
        * 1.05;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_label)
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (name, pts)) in data.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    r: &Report,
    subject: Subject,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (left, right) = root.split_horizontally(root.dim_in_pixel().0 / 2);
    let (err, ent) = lines(r, subject);
    let what = match subject {
        Subject::Ball => "ball".to_string(),
        Subject::Robot(i) => r
            .series
            .first()
            .and_then(|s| s.robots.get(i))
            .map_or("robot".into(), |x| format!("robot {}", x.0)),
        Subject::Robots => "robots".to_string(),
    };
    panel(
        &left,
        &format!("{}: {what} error", r.scenario),
        "error (m)",
        &err,
    )?;
    panel(
        &right,
        &format!("{}: {what} entropy", r.scenario),
        "entropy (bits)",
        &ent,
    )?;
    root.present().map_err(|e| e.to_string())
}

/// Writes `<scenario>.png` and `<scenario>.svg` into `dir`.
pub fn write_plots(r: &Report, subject: Subject, dir: &Path) -> Result<(), String> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let (w, h) = (1200u32, 450u32);
    let svg = dir.join(format!("{}.svg", r.scenario));
    draw(
        SVGBackend::new(&svg, (w, h)).into_drawing_area(),
        r,
        subject,
    )?;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    draw(
        BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area(),
        r,
        subject,
    )?;
    let img = image::RgbImage::from_raw(w, h, buf).ok_or("bitmap size")?;
    img.save(dir.join(format!("{}.png", r.scenario)))
        .map_err(|e| e.to_string())
}
