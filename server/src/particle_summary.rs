//! Summaries of weighted 2-D point sets (ball particles, the positions of pose
//! particles): modes by mean shift from the densest histogram cell, and the histogram
//! entropy in bits.

use crate::entropy::{BALL_CELL_XY, histogram_entropy_bits};
use crate::estimate::{BallEstimate, BallMode};
use crate::geometry::Vec2;
use nalgebra::Matrix2;
use rustc_hash::FxHashMap as HashMap;

/// One mode: weighted mean and covariance of the points that belong to it.
#[derive(Debug, Clone, PartialEq)]
pub struct Mode {
    pub mean: Vec2,
    pub covariance: Matrix2<f64>,
    /// Share of the total weight, (0, 1].
    pub weight: f64,
    /// Indices of its points.
    pub members: Vec<usize>,
}

impl From<&Mode> for BallMode {
    fn from(m: &Mode) -> Self {
        Self {
            position: m.mean,
            covariance: m.covariance,
            weight: m.weight,
        }
    }
}

/// Indices of up to `n` of `len` items, evenly strided, for sampling particle sets.
pub fn strided(len: usize, n: usize) -> impl Iterator<Item = usize> {
    let n = n.min(len);
    (0..n).map(move |k| k * len / n)
}

/// Most modes a ball estimate reports.
pub const MAX_BALL_MODES: usize = 4;

/// A ball estimate from weighted ball points: modes (mean shift, `mode_radius`, those
/// above `mode_threshold`), the dominant one as the estimate with `velocity_of` it,
/// and the histogram entropy. Without any mode: the plain mean and a covariance that
/// says "unknown".
pub fn ball_estimate(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    mode_radius: f64,
    mode_threshold: f64,
    last_update_us: u64,
    velocity_of: impl FnOnce(&Mode) -> Vec2,
) -> BallEstimate {
    let bins = CellBins::new(xs, ys, BALL_CELL_XY);
    let modes = modes_in(
        xs,
        ys,
        ws,
        &bins,
        mode_radius,
        MAX_BALL_MODES,
        mode_threshold,
    );
    let entropy = histogram_entropy_bits(bins.histogram(ws, |_| true));
    let (position, covariance, velocity) = match modes.first() {
        Some(m) => (m.mean, m.covariance, velocity_of(m)),
        None => {
            let n = xs.len().max(1) as f64;
            (
                Vec2::new(xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n),
                nalgebra::Matrix2::from_diagonal_element(1e3),
                Vec2::zeros(),
            )
        }
    };
    BallEstimate {
        available: true,
        position,
        velocity,
        covariance,
        modes: modes.iter().map(BallMode::from).collect(),
        entropy_bits: entropy,
        last_update_us,
        observed_at_us: None,
    }
}

fn cell_of(x: f64, y: f64, cell: f64) -> (i64, i64) {
    (floor_i64(x / cell), floor_i64(y / cell))
}

/// ⌊v⌋ as an integer without a call to libm's floor (which the baseline x86-64
/// target does not inline); the same value for every finite `v` within ±2⁶³.
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    t - i64::from((t as f64) > v)
}

/// Largest bounding grid indexed directly; larger spreads fall back to hashing.
const DENSE_MAX_CELLS: usize = 1 << 16;

/// The histogram cell of every point as a compact bin index, computed once so the
/// repeated histograms of the mode search and the entropy need no hashing.
pub struct CellBins {
    of_point: Vec<u32>,
    cells: Vec<(i64, i64)>,
    cell: f64,
}

impl CellBins {
    pub fn new(xs: &[f64], ys: &[f64], cell: f64) -> Self {
        let keys: Vec<(i64, i64)> = xs
            .iter()
            .zip(ys)
            .map(|(&x, &y)| cell_of(x, y, cell))
            .collect();
        let (mut x0, mut x1, mut y0, mut y1) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
        for &(kx, ky) in &keys {
            (x0, x1, y0, y1) = (x0.min(kx), x1.max(kx), y0.min(ky), y1.max(ky));
        }
        let mut cells = Vec::new();
        let mut of_point = Vec::with_capacity(keys.len());
        let span = |a: i64, b: i64| usize::try_from(b.saturating_sub(a)).ok()?.checked_add(1);
        let dense = match (span(x0, x1), span(y0, y1)) {
            (Some(nx), Some(ny)) => nx
                .checked_mul(ny)
                .filter(|&c| c <= DENSE_MAX_CELLS)
                .map(|c| (nx, c)),
            _ => None,
        };
        if let Some((nx, count)) = dense {
            let mut table = vec![u32::MAX; count];
            for &(kx, ky) in &keys {
                let slot = &mut table[(kx - x0) as usize + (ky - y0) as usize * nx];
                if *slot == u32::MAX {
                    *slot = cells.len() as u32;
                    cells.push((kx, ky));
                }
                of_point.push(*slot);
            }
        } else {
            let mut table: HashMap<(i64, i64), u32> = HashMap::default();
            for &k in &keys {
                let next = cells.len() as u32;
                let bin = *table.entry(k).or_insert_with(|| {
                    cells.push(k);
                    next
                });
                of_point.push(bin);
            }
        }
        Self {
            of_point,
            cells,
            cell,
        }
    }

    /// Weight per bin of the points `include` accepts.
    pub fn histogram(&self, ws: &[f64], include: impl Fn(usize) -> bool) -> Vec<f64> {
        let mut hist = vec![0.0; self.cells.len()];
        for (i, (&bin, &w)) in self.of_point.iter().zip(ws).enumerate() {
            if include(i) {
                hist[bin as usize] += w;
            }
        }
        hist
    }

    /// Number of bins (occupied cells).
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// The bin of point `i`.
    pub fn bin_of(&self, i: usize) -> usize {
        self.of_point[i] as usize
    }

    /// Centre of bin `bin`.
    fn centre(&self, bin: usize) -> Vec2 {
        let (cx, cy) = self.cells[bin];
        Vec2::new((cx as f64 + 0.5) * self.cell, (cy as f64 + 0.5) * self.cell)
    }
}

/// Histogram entropy (bits) of poses on cells of `cell_xy` × `cell_xy` × `cell_theta`
/// (headings in (−π, π]).
pub fn pose_entropy_bits(
    xs: &[f64],
    ys: &[f64],
    ts: &[f64],
    ws: &[f64],
    cell_xy: f64,
    cell_theta: f64,
) -> f64 {
    let bins = CellBins::new(xs, ys, cell_xy);
    let per = ((std::f64::consts::TAU / cell_theta).ceil() as usize).max(1);
    let mut hist = vec![0.0; bins.len() * per];
    for (i, (&t, &w)) in ts.iter().zip(ws).enumerate() {
        let tb = (((t + std::f64::consts::PI) / cell_theta).floor().max(0.0) as usize).min(per - 1);
        hist[bins.bin_of(i) * per + tb] += w;
    }
    histogram_entropy_bits(hist)
}

/// Histogram entropy (bits) of the points on square cells of side `cell`.
pub fn entropy_bits(xs: &[f64], ys: &[f64], ws: &[f64], cell: f64) -> f64 {
    histogram_entropy_bits(CellBins::new(xs, ys, cell).histogram(ws, |_| true))
}

/// Mean shift from `start` with a flat kernel of `radius` over the points `skip` does
/// not exclude (at most 5 steps, until it moves less than 1 mm); `members` gets the
/// points within `radius` of the last step's centre, and the final centre is returned.
pub fn mean_shift(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    start: Vec2,
    radius: f64,
    skip: impl Fn(usize) -> bool,
    members: &mut Vec<usize>,
) -> Vec2 {
    let r2 = radius * radius;
    // Skipped points get weight 0: the steps then run without branches (adding
    // 0.0 leaves every sum bit for bit as it was).
    let kept: Vec<f64> = (0..ws.len())
        .map(|i| if skip(i) { 0.0 } else { 1.0 })
        .collect();
    let mut centre = start;
    let mut last = start;
    for _ in 0..5 {
        last = centre;
        let (mut sx, mut sy, mut w) = (0.0, 0.0, 0.0);
        for i in 0..xs.len().min(ys.len()).min(ws.len()) {
            let d2 = (xs[i] - centre.x).powi(2) + (ys[i] - centre.y).powi(2);
            let k = if d2 <= r2 { kept[i] * ws[i] } else { 0.0 };
            sx += xs[i] * k;
            sy += ys[i] * k;
            w += k;
        }
        if w <= 0.0 {
            break;
        }
        let next = Vec2::new(sx, sy) / w;
        let moved = (next - centre).norm();
        centre = next;
        if moved < 1e-3 {
            break;
        }
    }
    members.clear();
    members.extend(
        (0..xs.len()).filter(|&i| {
            kept[i] > 0.0 && (xs[i] - last.x).powi(2) + (ys[i] - last.y).powi(2) <= r2
        }),
    );
    centre
}

/// Up to `max_modes` modes, heaviest first. Each starts at the heaviest histogram cell
/// (side `cell`) of the points not yet assigned, moves by mean shift (points within
/// `radius`), and claims those points. Stops when the remaining weight is below
/// `min_weight` of the total.
pub fn find_modes(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    cell: f64,
    radius: f64,
    max_modes: usize,
    min_weight: f64,
) -> Vec<Mode> {
    let bins = CellBins::new(xs, ys, cell);
    modes_in(xs, ys, ws, &bins, radius, max_modes, min_weight)
}

fn modes_in(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    bins: &CellBins,
    radius: f64,
    max_modes: usize,
    min_weight: f64,
) -> Vec<Mode> {
    let total: f64 = ws.iter().sum();
    if total <= 0.0 || xs.is_empty() {
        return Vec::new();
    }
    let mut assigned = vec![false; xs.len()];
    let mut modes = Vec::new();
    while modes.len() < max_modes {
        let hist = bins.histogram(ws, |i| !assigned[i]);
        let left: f64 = hist.iter().sum();
        if left / total < min_weight {
            break;
        }
        let Some((densest, _)) = hist.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
            break;
        };
        let mut members = Vec::new();
        mean_shift(
            xs,
            ys,
            ws,
            bins.centre(densest),
            radius,
            |i| assigned[i],
            &mut members,
        );
        if members.is_empty() {
            break;
        }
        let mut w = 0.0;
        let mut mean = Vec2::zeros();
        for &i in &members {
            assigned[i] = true;
            mean += Vec2::new(xs[i], ys[i]) * ws[i];
            w += ws[i];
        }
        if w <= 0.0 {
            continue;
        }
        mean /= w;
        let mut cov = Matrix2::zeros();
        for &i in &members {
            let d = Vec2::new(xs[i], ys[i]) - mean;
            cov += d * d.transpose() * ws[i];
        }
        cov /= w;
        let weight = w / total;
        if weight < min_weight {
            continue;
        }
        modes.push(Mode {
            mean,
            covariance: cov,
            weight,
            members,
        });
    }
    modes.sort_by(|a, b| b.weight.total_cmp(&a.weight));
    modes
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn two_blobs_give_two_modes_with_their_weights() {
        let mut rng = StdRng::seed_from_u64(1);
        let n = Normal::new(0.0, 0.05).unwrap();
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for i in 0..1000 {
            let (cx, cy) = if i < 700 { (1.0, 0.5) } else { (-1.0, -0.5) };
            xs.push(cx + n.sample(&mut rng));
            ys.push(cy + n.sample(&mut rng));
        }
        let ws = vec![1.0; 1000];
        let modes = find_modes(&xs, &ys, &ws, 0.1, 0.3, 4, 0.05);
        assert_eq!(modes.len(), 2);
        assert!((modes[0].mean - Vec2::new(1.0, 0.5)).norm() < 0.02);
        assert!((modes[0].weight - 0.7).abs() < 0.01);
        assert!((modes[1].mean - Vec2::new(-1.0, -0.5)).norm() < 0.02);
        let sx = modes[0].covariance[(0, 0)].sqrt();
        assert!((sx - 0.05).abs() < 0.01, "σx {sx}");
    }

    #[test]
    fn entropy_of_spread_points_exceeds_that_of_a_blob() {
        let xs: Vec<f64> = (0..100).map(|i| i as f64 * 0.1 + 0.05).collect();
        let ys = vec![0.05; 100];
        let ws = vec![1.0; 100];
        assert!((entropy_bits(&xs, &ys, &ws, 0.1) - 100f64.log2()).abs() < 1e-9);
        let blob = vec![0.05; 100];
        assert_eq!(entropy_bits(&blob, &ys, &ws, 0.1), 0.0);
    }
}
