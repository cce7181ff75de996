//! Summaries of weighted 2-D point sets (ball particles, the positions of pose
//! particles): modes by mean shift from the densest histogram cell, and the histogram
//! entropy in bits.

use crate::estimate::{BallEstimate, BallMode};
use crate::particles::entropy::{BALL_CELL_XY, histogram_entropy_bits};
use crate::particles::lanes::{self, LANES, min_max};
use locus_field::geometry::Vec2;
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
    let hist = bins.histogram(ws);
    let entropy = histogram_entropy_bits(hist.iter().copied());
    let modes = modes_in(
        xs,
        ys,
        ws,
        &bins,
        hist,
        mode_radius,
        MAX_BALL_MODES,
        mode_threshold,
    );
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

/// The cell of a point, given 1 / cell side (a multiplication: two divisions per
/// point were most of the binning's time). Used for the grid's corners and the
/// hashed fallback; the points of a dense grid go through `grid_indices`.
fn cell_of(x: f64, y: f64, inv_cell: f64) -> (i64, i64) {
    ((x * inv_cell).floor() as i64, (y * inv_cell).floor() as i64)
}

/// Index in the bounding grid (`origin` its lowest cell, `nx` cells per row) of every
/// point, which lies inside it. Multiversioned: with SSE4.1 and up ⌊·⌋ is one vector
/// instruction, in the baseline a libm call.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn grid_indices(
    xs: &[f64],
    ys: &[f64],
    inv_cell: f64,
    origin: (i64, i64),
    nx: usize,
    out: &mut Vec<f64>,
) {
    let (ox, oy, nx) = (origin.0 as f64, origin.1 as f64, nx as f64);
    // Whole numbers, kept in f64 (a saturating cast per point would not vectorize);
    // never negative, as the points lie inside the grid.
    out.extend(
        xs.iter()
            .zip(ys)
            .map(|(&x, &y)| ((x * inv_cell).floor() - ox) + ((y * inv_cell).floor() - oy) * nx),
    );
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
        let n = xs.len().min(ys.len());
        let mut cells = Vec::new();
        let mut of_point = Vec::with_capacity(n);
        // The bounding grid from the extreme coordinates (⌊·⌋ is monotonic).
        let (fx0, fx1) = min_max(&xs[..n]);
        let (fy0, fy1) = min_max(&ys[..n]);
        let inv_cell = 1.0 / cell;
        let (x0, y0) = cell_of(fx0, fy0, inv_cell);
        let (x1, y1) = cell_of(fx1, fy1, inv_cell);
        let span = |a: i64, b: i64| usize::try_from(b.saturating_sub(a)).ok()?.checked_add(1);
        let dense = match (span(x0, x1), span(y0, y1)) {
            (Some(nx), Some(ny)) if n > 0 => nx
                .checked_mul(ny)
                .filter(|&c| c <= DENSE_MAX_CELLS)
                .map(|c| (nx, c)),
            _ => None,
        };
        if let Some((nx, count)) = dense {
            let mut grid = Vec::with_capacity(n);
            grid_indices(&xs[..n], &ys[..n], inv_cell, (x0, y0), nx, &mut grid);
            let mut table = vec![u32::MAX; count];
            for &g in &grid {
                let g = (g as usize).min(count - 1);
                let slot = &mut table[g];
                if *slot == u32::MAX {
                    *slot = cells.len() as u32;
                    cells.push((x0 + (g % nx) as i64, y0 + (g / nx) as i64));
                }
                of_point.push(*slot);
            }
        } else {
            let mut table: HashMap<(i64, i64), u32> = HashMap::default();
            for (&x, &y) in xs.iter().zip(ys) {
                let k = cell_of(x, y, inv_cell);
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

    /// Weight per bin. Two interleaved tables: resampled copies sit next to each other
    /// in the same bin, and one table would chain every addition on the one before.
    pub fn histogram(&self, ws: &[f64]) -> Vec<f64> {
        let mut hist = vec![0.0; self.cells.len()];
        let mut odd = vec![0.0; self.cells.len()];
        let mut pairs = self.of_point.chunks_exact(2).zip(ws.chunks_exact(2));
        for (bins, w) in &mut pairs {
            hist[bins[0] as usize] += w[0];
            odd[bins[1] as usize] += w[1];
        }
        let n = self.of_point.len().min(ws.len());
        if n % 2 == 1 {
            hist[self.of_point[n - 1] as usize] += ws[n - 1];
        }
        hist.iter_mut().zip(&odd).for_each(|(h, o)| *h += o);
        hist
    }

    /// Number of bins (occupied cells).
    pub fn len(&self) -> usize {
        self.cells.len()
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

/// Pose cells: the (x, y) cells of `CellBins` times heading cells of `cell_theta`
/// (headings in (−π, π]), numbered densely over the occupied (x, y) cells.
pub struct PoseCells {
    bins: CellBins,
    per: usize,
    cell_theta: f64,
}

impl PoseCells {
    pub fn new(xs: &[f64], ys: &[f64], cell_xy: f64, cell_theta: f64) -> Self {
        Self {
            bins: CellBins::new(xs, ys, cell_xy),
            per: ((std::f64::consts::TAU / cell_theta).ceil() as usize).max(1),
            cell_theta,
        }
    }

    /// Number of cell indices (`cell_of` is below it).
    pub fn len(&self) -> usize {
        self.bins.len() * self.per
    }

    /// The cell of pose `i` of the set, whose heading is `theta`.
    pub fn cell_of(&self, i: usize, theta: f64) -> usize {
        // The quotient is not negative (headings in (−π, π]): truncation is ⌊·⌋
        // without a libm call.
        let tb = (((theta + std::f64::consts::PI) / self.cell_theta).max(0.0) as usize)
            .min(self.per - 1);
        self.bins.bin_of(i) * self.per + tb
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
    let cells = PoseCells::new(xs, ys, cell_xy, cell_theta);
    let mut hist = vec![0.0; cells.len()];
    for (i, (&t, &w)) in ts.iter().zip(ws).enumerate() {
        hist[cells.cell_of(i, t)] += w;
    }
    histogram_entropy_bits(hist)
}

/// Histogram entropy (bits) of the points on square cells of side `cell` (the tests'
/// reference for the ball summary's entropy).
#[cfg(test)]
fn entropy_bits(xs: &[f64], ys: &[f64], ws: &[f64], cell: f64) -> f64 {
    histogram_entropy_bits(CellBins::new(xs, ys, cell).histogram(ws))
}

/// Mean shift from `start` with a flat kernel of `radius` (at most 5 steps, until it
/// moves less than 1 mm); `members` gets the points within `radius` of the last
/// step's centre and `outside` (if given) all others, both in index order. Returns
/// the final centre (the weighted mean of `members`) and their total weight.
pub fn mean_shift(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    start: Vec2,
    radius: f64,
    members: &mut Vec<usize>,
    outside: Option<&mut Vec<usize>>,
) -> (Vec2, f64) {
    let r2 = radius * radius;
    let n = xs.len().min(ys.len()).min(ws.len());
    let (xs, ys, ws) = (&xs[..n], &ys[..n], &ws[..n]);
    let mut centre = start;
    let mut last = start;
    let mut weight = 0.0;
    for _ in 0..5 {
        last = centre;
        let [sx, sy, w] = shift_sums(xs, ys, ws, (centre.x, centre.y), r2);
        weight = w;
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
    // Branch-free split: every index is written to both lists, and the count of the
    // list it belongs to advances (at the kernel's edge a branch would be
    // mispredicted half the time).
    let mut rest = Vec::new();
    let outside = outside.unwrap_or(&mut rest);
    members.clear();
    members.resize(n, 0);
    outside.clear();
    outside.resize(n, 0);
    let (mut count_in, mut count_out) = (0, 0);
    for i in 0..n {
        let inside = (xs[i] - last.x).powi(2) + (ys[i] - last.y).powi(2) <= r2;
        members[count_in] = i;
        outside[count_out] = i;
        count_in += usize::from(inside);
        count_out += usize::from(!inside);
    }
    members.truncate(count_in);
    outside.truncate(count_out);
    (centre, weight)
}

/// One mean-shift step's sums Σx·w, Σy·w, Σw over the points within √`r2` of
/// `centre`, in independent lanes; multiversioned for the wider vector units.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn shift_sums(xs: &[f64], ys: &[f64], ws: &[f64], centre: (f64, f64), r2: f64) -> [f64; 3] {
    const L: usize = 2 * LANES;
    // Three flat lane arrays (one 2-D array kept the compiler from vectorizing).
    let (mut sx, mut sy, mut sw) = ([0.0; L], [0.0; L], [0.0; L]);
    let chunks = xs
        .chunks_exact(L)
        .zip(ys.chunks_exact(L))
        .zip(ws.chunks_exact(L));
    for ((x, y), w) in chunks {
        for k in 0..L {
            let (dx, dy) = (x[k] - centre.0, y[k] - centre.1);
            let wk = if dx * dx + dy * dy <= r2 { w[k] } else { 0.0 };
            sx[k] += x[k] * wk;
            sy[k] += y[k] * wk;
            sw[k] += wk;
        }
    }
    let tail = xs.len() / L * L;
    for i in tail..xs.len().min(ys.len()).min(ws.len()) {
        let (dx, dy) = (xs[i] - centre.0, ys[i] - centre.1);
        let wk = if dx * dx + dy * dy <= r2 { ws[i] } else { 0.0 };
        sx[0] += xs[i] * wk;
        sy[0] += ys[i] * wk;
        sw[0] += wk;
    }
    [sx, sy, sw].map(|lanes| lanes.iter().sum::<f64>())
}

/// Weighted covariance of all the points; None when their weights sum to nothing.
pub fn weighted_covariance(xs: &[f64], ys: &[f64], ws: &[f64]) -> Option<Matrix2<f64>> {
    let total = lanes::sum(ws);
    if total <= 0.0 || !total.is_finite() {
        return None;
    }
    let n = xs.len().min(ys.len()).min(ws.len());
    let [wx, wy] = lanes::sum_range(n, |i| [ws[i] * xs[i], ws[i] * ys[i]]);
    let (mx, my) = (wx / total, wy / total);
    let [cxx, cxy, cyy] = lanes::sum_range(n, |i| {
        let (dx, dy) = (xs[i] - mx, ys[i] - my);
        [ws[i] * dx * dx, ws[i] * dx * dy, ws[i] * dy * dy]
    });
    Some(Matrix2::new(cxx, cxy, cxy, cyy) / total)
}

/// Weighted covariance of the points `members` about `mean`, `total` their weight.
fn covariance(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    members: &[usize],
    mean: Vec2,
    total: f64,
) -> Matrix2<f64> {
    let [cxx, cxy, cyy] = lanes::sum_over(members, |i| {
        let (dx, dy) = (xs[i] - mean.x, ys[i] - mean.y);
        [dx * dx * ws[i], dx * dy * ws[i], dy * dy * ws[i]]
    });
    Matrix2::new(cxx, cxy, cxy, cyy) / total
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
    let hist = bins.histogram(ws);
    modes_in(xs, ys, ws, &bins, hist, radius, max_modes, min_weight)
}

/// `find_modes` on precomputed bins and their histogram `hist` of all points.
#[allow(clippy::too_many_arguments)]
fn modes_in(
    xs: &[f64],
    ys: &[f64],
    ws: &[f64],
    bins: &CellBins,
    mut hist: Vec<f64>,
    radius: f64,
    max_modes: usize,
    min_weight: f64,
) -> Vec<Mode> {
    let total = lanes::sum(ws);
    if total <= 0.0 || xs.is_empty() {
        return Vec::new();
    }
    // The points no mode has claimed yet, in index order, with their coordinates
    // gathered so each later mean shift runs over them alone, contiguously.
    let mut remaining: Vec<usize> = Vec::new();
    let (mut rx, mut ry, mut rw) = (Vec::new(), Vec::new(), Vec::new());
    let (mut local, mut local_out) = (Vec::new(), Vec::new());
    let mut left = total;
    let mut modes = Vec::new();
    while modes.len() < max_modes {
        if left / total < min_weight {
            break;
        }
        let Some((densest, _)) = hist.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
            break;
        };
        let start = bins.centre(densest);
        let (mean, w, members) = if modes.is_empty() {
            let shift = mean_shift(xs, ys, ws, start, radius, &mut local, Some(&mut remaining));
            (shift.0, shift.1, std::mem::take(&mut local))
        } else {
            rx.clear();
            ry.clear();
            rw.clear();
            rx.extend(remaining.iter().map(|&i| xs[i]));
            ry.extend(remaining.iter().map(|&i| ys[i]));
            rw.extend(remaining.iter().map(|&i| ws[i]));
            let (mean, w) = mean_shift(
                &rx,
                &ry,
                &rw,
                start,
                radius,
                &mut local,
                Some(&mut local_out),
            );
            let members = local.iter().map(|&j| remaining[j]).collect();
            let rest: Vec<usize> = local_out.iter().map(|&j| remaining[j]).collect();
            remaining = rest;
            (mean, w, members)
        };
        if members.is_empty() {
            break;
        }
        // The mean shift's weight is that of exactly these members.
        left -= w;
        // The histogram of what is left (few points once the first mode is out).
        hist.iter_mut().for_each(|h| *h = 0.0);
        for &i in &remaining {
            hist[bins.bin_of(i)] += ws[i];
        }
        if w <= 0.0 {
            continue;
        }
        let cov = covariance(xs, ys, ws, &members, mean, w);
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
