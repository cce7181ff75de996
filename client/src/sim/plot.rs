//! Plots of error and entropy over time (PNG and SVG), the compared methods side by
//! side as in the paper's Fig. 6 and Fig. 8: a row for the ball and a row for every
//! robot (each row only where the run has data for it), legends beside the data,
//! disturbances (kicks, crashes, a kidnapping) as labelled vertical lines, and the
//! error axes clipped above the bulk of the data so early global localization does
//! not flatten the rest (clipped values are drawn at the top edge).

use super::report::Report;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, see assets/DejaVuSans-LICENSE.txt), so plots
/// need no system fonts.
const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Width of one row and height of one row, px.
const WIDTH: u32 = 1440;
const ROW_HEIGHT: u32 = 420;
/// Width of the legend column beside each panel, px.
const LEGEND_WIDTH: u32 = 200;

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Only fails on a malformed font file, which the tests would show.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

type Line = (String, Vec<(f64, f64)>);

/// One row of the figure: what it shows and its (error, entropy) lines.
struct Row {
    what: &'static str,
    error: Vec<Line>,
    entropy: Vec<Line>,
}

/// The ball row (one line per method) and the robots row (one per method and robot),
/// each only if it has data.
fn rows(r: &Report) -> Vec<Row> {
    let many = r.series.len() > 1;
    let mut ball = Row {
        what: "ball",
        error: Vec::new(),
        entropy: Vec::new(),
    };
    let mut robots = Row {
        what: "robots",
        error: Vec::new(),
        entropy: Vec::new(),
    };
    for s in &r.series {
        if !s.ball.is_empty() {
            ball.error.push((
                s.method.clone(),
                s.ball.iter().map(|b| (b.0, b.1)).collect(),
            ));
            ball.entropy.push((
                s.method.clone(),
                s.ball.iter().map(|b| (b.0, b.2)).collect(),
            ));
        }
        for (id, rows) in &s.robots {
            let name = if many {
                format!("{} {id}", s.method)
            } else {
                id.clone()
            };
            robots
                .error
                .push((name.clone(), rows.iter().map(|x| (x.0, x.1)).collect()));
            // The border localizers' Gaussian belief has no histogram entropy (0).
            if rows.iter().any(|x| x.3 > 0.0) {
                robots
                    .entropy
                    .push((name, rows.iter().map(|x| (x.0, x.3)).collect()));
            }
        }
    }
    [ball, robots]
        .into_iter()
        .filter(|row| !row.error.is_empty())
        .collect()
}

/// The top of a y axis: a little above the 95th percentile of the values, but never
/// above their max — so a few huge values (a robot still globally lost) are clipped.
fn y_top(data: &[Line]) -> f64 {
    let mut v: Vec<f64> = data
        .iter()
        .flat_map(|l| l.1.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(f64::total_cmp);
    let max = v[v.len() - 1];
    let p95 = v[((v.len() - 1) as f64 * 0.95) as usize];
    (p95 * 1.3).max(0.05).min(max * 1.05).max(0.01)
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    data: &[Line],
    events: &[(f64, String)],
    x_max: f64,
    clip: bool,
) -> Result<(), String> {
    let (plot_area, legend_area) = area.split_horizontally(area.dim_in_pixel().0 - LEGEND_WIDTH);
    let y_max = if clip {
        y_top(data)
    } else {
        data.iter()
            .flat_map(|l| l.1.iter().map(|p| p.1))
            .filter(|v| v.is_finite())
            .fold(0.01f64, f64::max)
            * 1.05
    };
    let mut chart = ChartBuilder::on(&plot_area)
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
    // Disturbances first, so the data is drawn over them.
    let grey = RGBColor(120, 120, 120);
    for (t, label) in events {
        chart
            .draw_series(DashedLineSeries::new(
                [(*t, 0.0), (*t, y_max)],
                6,
                4,
                grey.stroke_width(1),
            ))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(std::iter::once(Text::new(
                label.clone(),
                (*t + x_max * 0.004, y_max * 0.97),
                ("sans-serif", 13).into_font().color(&grey),
            )))
            .map_err(|e| e.to_string())?;
    }
    for (i, (_, pts)) in data.iter().enumerate() {
        let style = Palette99::pick(i).to_rgba().stroke_width(2);
        let clipped: Vec<(f64, f64)> = pts.iter().map(|&(t, v)| (t, v.min(y_max))).collect();
        // Segment by segment: a wide polyline's miter joins spike far out of the
        // panel where the error jumps up and down between two frames.
        chart
            .draw_series(
                clipped
                    .windows(2)
                    .map(|w| PathElement::new(vec![w[0], w[1]], style)),
            )
            .map_err(|e| e.to_string())?;
    }
    legend(&legend_area, data)
}

/// The names of the lines in their colours, in a column beside the panel.
fn legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, data: &[Line]) -> Result<(), String> {
    let step = (((area.dim_in_pixel().1 as i32) - 60) / data.len().max(1) as i32).clamp(10, 22);
    for (i, (name, _)) in data.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let y = 40 + i as i32 * step;
        area.draw(&PathElement::new(
            vec![(4, y), (28, y)],
            color.stroke_width(3),
        ))
        .map_err(|e| e.to_string())?;
        area.draw(&Text::new(
            name.clone(),
            (34, y - 7),
            ("sans-serif", 14).into_font(),
        ))
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, r: &Report) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let rows = rows(r);
    let x_max = r
        .series
        .iter()
        .flat_map(|s| {
            s.ball
                .iter()
                .map(|b| b.0)
                .chain(s.robots.iter().flat_map(|(_, v)| v.iter().map(|x| x.0)))
        })
        .fold(0.1f64, f64::max);
    let areas = root.split_evenly((rows.len().max(1), 1));
    for (row, area) in rows.iter().zip(&areas) {
        let (left, right) = area.split_horizontally(area.dim_in_pixel().0 / 2);
        panel(
            &left,
            &format!("{}: {} error", r.scenario, row.what),
            "error (m)",
            &row.error,
            &r.events,
            x_max,
            true,
        )?;
        if !row.entropy.is_empty() {
            panel(
                &right,
                &format!("{}: {} entropy", r.scenario, row.what),
                "entropy (bits)",
                &row.entropy,
                &r.events,
                x_max,
                false,
            )?;
        }
    }
    root.present().map_err(|e| e.to_string())
}

/// The figure's size: one row for the ball and one for the robots, where present.
pub fn plot_size(r: &Report) -> (u32, u32) {
    (WIDTH, ROW_HEIGHT * rows(r).len().max(1) as u32)
}

/// Writes `<scenario>.png` and `<scenario>.svg` into `dir`.
pub fn write_plots(r: &Report, dir: &Path) -> Result<(), String> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let (w, h) = plot_size(r);
    let svg = dir.join(format!("{}.svg", r.scenario));
    draw(SVGBackend::new(&svg, (w, h)).into_drawing_area(), r)?;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    draw(
        BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area(),
        r,
    )?;
    let img = image::RgbImage::from_raw(w, h, buf).ok_or("bitmap size")?;
    img.save(dir.join(format!("{}.png", r.scenario)))
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::report::MethodSeries;

    /// A run with a ball, two robots (one of them lost far off for a moment) and a
    /// kick at 1 s.
    fn report() -> Report {
        let t = |k: usize| k as f64 * 0.1;
        Report {
            scenario: "plot-test".into(),
            series: vec![MethodSeries {
                method: "relations".into(),
                ball: (0..30).map(|k| (t(k), 0.1, 3.0)).collect(),
                robots: vec![
                    (
                        "walker".into(),
                        (0..30).map(|k| (t(k), 0.05, 0.01, 2.0)).collect(),
                    ),
                    (
                        "lost".into(),
                        (0..30)
                            .map(|k| (t(k), if k == 10 { 50.0 } else { 0.2 }, 0.1, 4.0))
                            .collect(),
                    ),
                ],
            }],
            events: vec![(1.0, "kick".into())],
            ..Report::default()
        }
    }

    #[test]
    fn the_figure_has_a_ball_row_a_robots_row_legends_and_marked_events() {
        let r = report();
        let dir = std::env::temp_dir().join(format!("locus-plot-test-{}", std::process::id()));
        write_plots(&r, &dir).unwrap();
        let svg = std::fs::read_to_string(dir.join("plot-test.svg")).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        for caption in [
            "plot-test: ball error",
            "plot-test: ball entropy",
            "plot-test: robots error",
            "plot-test: robots entropy",
        ] {
            assert!(svg.contains(caption), "{caption}");
        }
        // Each robot is named in the legends of both robot panels.
        for id in ["walker", "lost"] {
            assert_eq!(svg.matches(&format!(">\n{id}\n<")).count(), 2, "{id}");
        }
        // The kick is labelled in all four panels.
        assert_eq!(svg.matches(">\nkick\n<").count(), 4);
        assert_eq!(plot_size(&r), (WIDTH, 2 * ROW_HEIGHT));
    }

    #[test]
    fn an_outlier_does_not_set_the_error_axis() {
        let rows = rows(&report());
        let top = y_top(&rows[1].error);
        assert!(top > 0.2 && top < 1.0, "axis top {top} m, the outlier 50 m");
    }
}
