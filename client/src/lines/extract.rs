//! Border-line extraction (Marando, Piaggio & Scalzo §3.1): scan every second column of
//! a classified image from the top for the white→green transition of the wall's foot,
//! with a counting mask that a noisy pixel or black writing on the wall does not fool,
//! stop where the field's green takes over, map the transitions to floor points through
//! the calibrated table, fit x = a·y + b incrementally with a sliding 8-point window,
//! and keep only segments that pass the paper's six rejection rules.

use super::camera::{Camera, FloorTable};
use super::image::{Class, ClassImage};

/// Extraction thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtractParams {
    /// Scan every `column_step`-th column.
    pub column_step: usize,
    /// Length of the counting mask above and below a candidate transition, px.
    pub mask: usize,
    /// White pixels the mask above and green pixels the mask below must hold.
    pub min_white: usize,
    pub min_green: usize,
    /// The scan stops when the mask above holds this many green pixels.
    pub stop_green: usize,
    /// Points of the first fit of a segment, and of the sliding window.
    pub window: usize,
    /// A point is off the line when farther than `off_line_m + off_line_per_m·x`.
    pub off_line_m: f64,
    pub off_line_per_m: f64,
    /// A segment ends when the window holds more than this many off-line points.
    pub max_off_line: usize,
    /// Neighbouring points farther apart than this start a new segment, m.
    pub max_gap_m: f64,
    /// Rejection rules: fewest points, steepest slope |a| (the line nearly along the
    /// view), shortest real length, farthest end, tolerance of the right angle between
    /// two lines.
    pub min_points: usize,
    pub max_slope: f64,
    pub min_length_m: f64,
    pub max_range_m: f64,
    pub right_angle_tolerance_rad: f64,
    /// Pieces of one wall (split by a goal mouth) are merged when their directions
    /// differ by less than this and their lines by less than `merge_offset_m`.
    pub merge_angle_rad: f64,
    pub merge_offset_m: f64,
    /// Goal-coloured pixels a column needs to see the goal, and columns the goal needs.
    pub goal_min_pixels: usize,
    pub goal_min_columns: usize,
}

impl Default for ExtractParams {
    fn default() -> Self {
        Self {
            column_step: 2,
            mask: 6,
            min_white: 4,
            min_green: 4,
            stop_green: 5,
            window: 8,
            off_line_m: 0.02,
            off_line_per_m: 0.015,
            max_off_line: 4,
            max_gap_m: 0.3,
            min_points: 10,
            max_slope: 3.0,
            min_length_m: 0.4,
            max_range_m: 4.5,
            right_angle_tolerance_rad: 10f64.to_radians(),
            merge_angle_rad: 3f64.to_radians(),
            merge_offset_m: 0.06,
            goal_min_pixels: 4,
            goal_min_columns: 3,
        }
    }
}

/// A border-line segment in the robot frame, m, with its fitted line x = a·y + b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub start: (f64, f64),
    pub end: (f64, f64),
    pub a: f64,
    pub b: f64,
    pub points: usize,
}

impl Segment {
    pub fn length(&self) -> f64 {
        (self.end.0 - self.start.0).hypot(self.end.1 - self.start.1)
    }

    /// Perpendicular distance from the robot to the line, m.
    pub fn distance(&self) -> f64 {
        self.b.abs() / (1.0 + self.a * self.a).sqrt()
    }

    /// Bearing of the foot of the perpendicular from the robot: the wall's normal
    /// direction in the robot frame, rad.
    pub fn normal_bearing(&self) -> f64 {
        // x − a·y = b: the normal (1, −a) scaled to point at the line.
        let s = self.b.signum();
        (-self.a * s).atan2(s)
    }

    /// Direction of the line in the robot frame, rad in (−π/2, π/2].
    fn direction(&self) -> f64 {
        // Along the line: (a, 1) per unit y.
        let d = self.a.atan2(1.0);
        if d <= -std::f64::consts::FRAC_PI_2 {
            d + std::f64::consts::PI
        } else {
            d
        }
    }
}

/// Why a fitted segment was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    TooFewPoints,
    TooInclined,
    TooShort,
    TooFar,
    NotRightAngle,
    ThreeOrMore,
}

/// A goal seen in the image: its colour and the bearing of its centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalSeen {
    pub class: Class,
    pub bearing: f64,
}

/// What one image yields.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Extraction {
    pub segments: Vec<Segment>,
    pub rejected: Vec<(Segment, Rejection)>,
    pub goal: Option<GoalSeen>,
    /// Border points found by the column scan.
    pub points: usize,
}

/// The extractor: parameters plus the camera's floor table.
#[derive(Debug, Clone)]
pub struct Extractor {
    pub params: ExtractParams,
    camera: Camera,
    table: FloorTable,
}

/// Running sums of the paper's regression x = a·y + b.
#[derive(Debug, Clone, Copy, Default)]
struct Fit {
    n: f64,
    sx: f64,
    sy: f64,
    sxy: f64,
    syy: f64,
}

impl Fit {
    fn add(&mut self, (x, y): (f64, f64)) {
        self.n += 1.0;
        self.sx += x;
        self.sy += y;
        self.sxy += x * y;
        self.syy += y * y;
    }

    /// (a, b), or None for a degenerate set (all points at one y).
    fn line(&self) -> Option<(f64, f64)> {
        let delta = self.n * self.syy - self.sy * self.sy;
        if delta.abs() < 1e-12 {
            return None;
        }
        let a = (self.n * self.sxy - self.sx * self.sy) / delta;
        let b = (-self.sxy * self.sy + self.sx * self.syy) / delta;
        Some((a, b))
    }
}

fn off_line((a, b): (f64, f64), (x, y): (f64, f64)) -> f64 {
    (x - a * y - b).abs() / (1.0 + a * a).sqrt()
}

impl Extractor {
    pub fn new(camera: Camera, params: ExtractParams) -> Self {
        Self {
            table: FloorTable::new(&camera, params.column_step),
            params,
            camera,
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The pixel edge of the wall's foot in one scan line: the first pixel of green
    /// below white, with the masks above and below agreeing; None when the field's
    /// green takes over first (the mask above a pixel holds `stop_green` green).
    ///
    /// In two loops that each predict well: first where the green takes over (one
    /// running count), then the first candidate edge before it, whose masks are
    /// counted only there; one loop sliding three counts past every noisy pixel was
    /// most of an extraction's time.
    fn transition(&self, line: &[Class]) -> Option<usize> {
        let p = &self.params;
        let m = p.mask;
        // A mask of no pixels sees no wall.
        if m == 0 || line.len() < 2 * m {
            return None;
        }
        let last = line.len() - m;
        let count = |range: &[Class], c: Class| range.iter().filter(|&&x| x == c).count();
        let mut green = count(&line[..m], Class::Green);
        let mut end = last + 1;
        for u in m..=last {
            if green >= p.stop_green {
                end = u;
                break;
            }
            green = green + usize::from(line[u] == Class::Green)
                - usize::from(line[u - m] == Class::Green);
        }
        (m..end).find(|&u| {
            line[u] == Class::Green
                && line[u - 1] == Class::White
                && count(&line[u - m..u], Class::White) >= p.min_white
                && count(&line[u..u + m], Class::Green) >= p.min_green
        })
    }

    /// Border points of the image (robot frame), in column order.
    pub fn border_points(&self, img: &ClassImage) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for (k, &v) in self.table.columns().iter().enumerate() {
            if v >= img.height {
                break;
            }
            if let Some(u) = self.transition(img.scan_line(v))
                && let Some(p) = self.table.point(k, u)
            {
                out.push(p);
            }
        }
        out
    }

    /// Splits the ordered points into straight pieces: a line through the first
    /// `window` points, extended point by point while the last `window` points hold
    /// at most `max_off_line` points off it.
    fn segment(&self, points: &[(f64, f64)]) -> Vec<Segment> {
        let p = &self.params;
        let tol = |x: f64| p.off_line_m + p.off_line_per_m * x;
        let mut out = Vec::new();
        let mut start = 0;
        while start + p.window <= points.len() {
            // A gap inside the first window: start after it.
            if let Some(g) =
                (start + 1..start + p.window).find(|&i| gap(points[i - 1], points[i]) > p.max_gap_m)
            {
                start = g;
                continue;
            }
            let mut fit = Fit::default();
            points[start..start + p.window]
                .iter()
                .for_each(|&q| fit.add(q));
            let Some(mut line) = fit.line() else {
                start += 1;
                continue;
            };
            let mut end = start + p.window;
            let mut members: Vec<(f64, f64)> = points[start..end].to_vec();
            while end < points.len() {
                if gap(points[end - 1], points[end]) > p.max_gap_m {
                    break;
                }
                let from = (end + 1).saturating_sub(p.window).max(start);
                let off = points[from..=end]
                    .iter()
                    .filter(|&&q| off_line(line, q) > tol(q.0))
                    .count();
                if off > p.max_off_line {
                    // The window has turned: cut before its first off-line point.
                    if let Some(first) =
                        (from..=end).find(|&i| off_line(line, points[i]) > tol(points[i].0))
                    {
                        end = first.max(start + p.window);
                        members.truncate(end - start);
                    }
                    break;
                }
                if off_line(line, points[end]) <= tol(points[end].0) {
                    fit.add(points[end]);
                    line = fit.line().unwrap_or(line);
                }
                members.push(points[end]);
                end += 1;
            }
            if let Some(s) = fitted(&members, tol) {
                out.push(s);
            }
            start = end;
        }
        out
    }

    /// Segments, rejections and the goal of one image.
    pub fn extract(&self, img: &ClassImage) -> Extraction {
        let points = self.border_points(img);
        let p = &self.params;
        let mut rejected = Vec::new();
        let mut kept = Vec::new();
        for s in self.segment(&points) {
            let far = s.start.0.hypot(s.start.1).max(s.end.0.hypot(s.end.1));
            let why = if s.points < p.min_points {
                Some(Rejection::TooFewPoints)
            } else if s.a.abs() > p.max_slope {
                Some(Rejection::TooInclined)
            } else if s.length() < p.min_length_m {
                Some(Rejection::TooShort)
            } else if far > p.max_range_m {
                Some(Rejection::TooFar)
            } else {
                None
            };
            match why {
                Some(r) => rejected.push((s, r)),
                None => kept.push(s),
            }
        }
        let mut segments = self.merge(kept);
        if segments.len() >= 3 {
            rejected.extend(segments.drain(..).map(|s| (s, Rejection::ThreeOrMore)));
        } else if segments.len() == 2 {
            let d = (segments[0].direction() - segments[1].direction()).abs();
            let d = d.min(std::f64::consts::PI - d);
            if (d - std::f64::consts::FRAC_PI_2).abs() > p.right_angle_tolerance_rad {
                rejected.extend(segments.drain(..).map(|s| (s, Rejection::NotRightAngle)));
            }
        }
        Extraction {
            segments,
            rejected,
            goal: self.goal(img),
            points: points.len(),
        }
    }

    /// Joins pieces of one wall (a goal mouth or a dropped column splits them).
    fn merge(&self, segments: Vec<Segment>) -> Vec<Segment> {
        let p = &self.params;
        let mut out: Vec<Segment> = Vec::new();
        for s in segments {
            let same = out.iter_mut().find(|o| {
                let d = (o.direction() - s.direction()).abs();
                let d = d.min(std::f64::consts::PI - d);
                let mid = (0.5 * (s.start.0 + s.end.0), 0.5 * (s.start.1 + s.end.1));
                d < p.merge_angle_rad && off_line((o.a, o.b), mid) < p.merge_offset_m
            });
            match same {
                Some(o) => {
                    // Refit over both by their point counts, keep the outer ends.
                    let (n1, n2) = (o.points as f64, s.points as f64);
                    let (a, b) = (
                        (o.a * n1 + s.a * n2) / (n1 + n2),
                        (o.b * n1 + s.b * n2) / (n1 + n2),
                    );
                    let ys = [o.start.1, o.end.1, s.start.1, s.end.1];
                    let (lo, hi) = ys
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &y| {
                            (l.min(y), h.max(y))
                        });
                    *o = Segment {
                        start: (a * hi + b, hi),
                        end: (a * lo + b, lo),
                        a,
                        b,
                        points: o.points + s.points,
                    };
                }
                None => out.push(s),
            }
        }
        out
    }

    /// The goal colour seen in the most columns, if enough and not cut by the image
    /// border, with the bearing of its middle.
    fn goal(&self, img: &ClassImage) -> Option<GoalSeen> {
        let p = &self.params;
        // Both goal colours in one branch-free pass per column: scanning each colour
        // separately read every column twice and was most of an extraction's time.
        let mut found: [Vec<(usize, f64)>; 2] = [Vec::new(), Vec::new()];
        for v in (0..img.height).step_by(p.column_step.max(1)) {
            for (cols, (n, sum)) in found.iter_mut().zip(goal_pixels(img.scan_line(v))) {
                if n >= p.goal_min_pixels {
                    cols.push((v, sum as f64 / n as f64 + 0.5));
                }
            }
        }
        let mut best: Option<(Class, Vec<(usize, f64)>)> = None;
        for (class, cols) in [Class::Blue, Class::Yellow].into_iter().zip(found) {
            if cols.len() >= p.goal_min_columns
                && best.as_ref().is_none_or(|b| cols.len() > b.1.len())
            {
                best = Some((class, cols));
            }
        }
        let (class, cols) = best?;
        let (first, last) = (cols.first()?, cols.last()?);
        let step = p.column_step.max(1);
        if first.0 < step || last.0 + step >= img.height {
            return None;
        }
        let b1 = self.camera.bearing(first.1, first.0 as f64 + 0.5);
        let b2 = self.camera.bearing(last.1, last.0 as f64 + 0.5);
        Some(GoalSeen {
            class,
            bearing: 0.5 * (b1 + b2),
        })
    }
}

/// Count and sum of the positions of the blue and of the yellow pixels in one scan
/// line, in that order. Summed in u32 lanes (they vectorize; u64 ones took the
/// extraction from 48 to 80 µs) over blocks short enough not to overflow, each
/// block's positions counted from its start.
fn goal_pixels(line: &[Class]) -> [(usize, usize); 2] {
    const BLOCK: usize = 4096;
    let mut out = [(0usize, 0usize); 2];
    for (k, block) in line.chunks(BLOCK).enumerate() {
        let (mut nb, mut sb, mut ny, mut sy) = (0u32, 0u32, 0u32, 0u32);
        for (u, &c) in (0u32..).zip(block) {
            let (b, y) = (u32::from(c == Class::Blue), u32::from(c == Class::Yellow));
            nb += b;
            sb += b * u;
            ny += y;
            sy += y * u;
        }
        let start = k * BLOCK;
        for (total, (n, sum)) in out.iter_mut().zip([(nb, sb), (ny, sy)]) {
            total.0 += n as usize;
            total.1 += sum as usize + n as usize * start;
        }
    }
    out
}

fn gap(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// The least-squares segment over `members` (refit on the points near the first
/// fit), its ends the outermost points projected on the line.
fn fitted(members: &[(f64, f64)], tol: impl Fn(f64) -> f64) -> Option<Segment> {
    let mut fit = Fit::default();
    members.iter().for_each(|&q| fit.add(q));
    let first = fit.line()?;
    let mut fit = Fit::default();
    members
        .iter()
        .filter(|&&q| off_line(first, q) <= tol(q.0))
        .for_each(|&q| fit.add(q));
    let (a, b) = fit.line().unwrap_or(first);
    let (lo, hi) = members
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), q| {
            (l.min(q.1), h.max(q.1))
        });
    Some(Segment {
        start: (a * hi + b, hi),
        end: (a * lo + b, lo),
        a,
        b,
        points: fit.n as usize,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The rule straight from its definition, every pixel on its own: the first `u`
    /// (from `mask` on, while a mask fits below) where the mask above does not yet
    /// hold `stop_green` green, that is green below white, with at least `min_white`
    /// white in the mask above and `min_green` green in the mask below.
    fn transition_by_definition(p: &ExtractParams, line: &[Class]) -> Option<usize> {
        let m = p.mask;
        if m == 0 || line.len() < 2 * m {
            return None;
        }
        let count = |r: &[Class], c: Class| r.iter().filter(|&&x| x == c).count();
        for u in m..=line.len() - m {
            let above = &line[u - m..u];
            if count(above, Class::Green) >= p.stop_green {
                return None;
            }
            if line[u] == Class::Green
                && line[u - 1] == Class::White
                && count(above, Class::White) >= p.min_white
                && count(&line[u..u + m], Class::Green) >= p.min_green
            {
                return Some(u);
            }
        }
        None
    }

    /// Counts and position sums of both goal colours, also over lines longer than a
    /// summing block.
    #[test]
    fn goal_pixels_count_and_sum_positions_of_each_colour() {
        let mut rng = StdRng::seed_from_u64(9);
        for len in [0, 1, 320, 4096, 4097, 10_000] {
            let line: Vec<Class> = (0..len)
                .map(|_| match rng.random_range(0..4) {
                    0 => Class::Blue,
                    1 => Class::Yellow,
                    2 => Class::White,
                    _ => Class::Green,
                })
                .collect();
            let naive = |class: Class| {
                let at: Vec<usize> = (0..len).filter(|&u| line[u] == class).collect();
                (at.len(), at.iter().sum::<usize>())
            };
            assert_eq!(
                goal_pixels(&line),
                [naive(Class::Blue), naive(Class::Yellow)],
                "{len}"
            );
        }
    }

    /// Columns like the camera's (room, wall with writing, carpet, in that order, with
    /// noisy pixels) and wholly random ones, of several lengths.
    #[test]
    fn the_scan_finds_what_the_definition_finds() {
        let extractor = Extractor::new(Camera::default(), ExtractParams::default());
        let mut rng = StdRng::seed_from_u64(5);
        let classes = Class::ALL;
        let (mut found, mut cases) = (0, 0);
        for len in [0, 5, 11, 12, 13, 40, 320] {
            for _ in 0..400 {
                let wall = rng.random_range(0..=len);
                let foot = rng.random_range(wall..=len);
                let noise = rng.random_range(0.0..0.3);
                let line: Vec<Class> = (0..len)
                    .map(|u| {
                        if rng.random_bool(noise) {
                            classes[rng.random_range(0..classes.len())]
                        } else if u < wall {
                            Class::Other
                        } else if u < foot {
                            if rng.random_bool(0.1) {
                                Class::Black
                            } else {
                                Class::White
                            }
                        } else {
                            Class::Green
                        }
                    })
                    .collect();
                let expected = transition_by_definition(&extractor.params, &line);
                assert_eq!(extractor.transition(&line), expected, "{line:?}");
                found += usize::from(expected.is_some());
                cases += 1;
            }
        }
        // Both outcomes are exercised.
        assert!(
            found > cases / 10 && found < cases * 9 / 10,
            "{found} of {cases}"
        );
    }
}
