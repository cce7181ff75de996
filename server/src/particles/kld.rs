//! KLD-sampling (Fox 2003): how many particles a belief needs, from the number of
//! histogram cells its particles occupy. A filter that is sure of itself (few cells)
//! runs with few particles; a spread or multi-modal belief gets up to the maximum.

use crate::particles::summary::{CellBins, PoseCells};

/// Particles enough that, with probability given by the standard-normal quantile `z`,
/// the Kullback-Leibler distance between the particle histogram and the true
/// posterior over `cells` occupied cells stays below `epsilon` (Fox 2003, eq. 13,
/// with the Wilson-Hilferty approximation of the χ² quantile).
pub(crate) fn kld_sample_count(cells: usize, epsilon: f64, z: f64) -> usize {
    if cells <= 1 || epsilon <= 0.0 {
        return if epsilon <= 0.0 { usize::MAX } else { 1 };
    }
    let k = (cells - 1) as f64;
    let a = 2.0 / (9.0 * k);
    let n = k / (2.0 * epsilon) * (1.0 - a + a.sqrt() * z).powi(3);
    n.ceil() as usize
}

/// The particle count for `cells` occupied cells: the KLD bound within
/// [`least`, `most`] (`least` itself at most `most`, at least 1).
pub(crate) fn kld_particle_count(
    cells: usize,
    epsilon: f64,
    z: f64,
    least: usize,
    most: usize,
) -> usize {
    kld_sample_count(cells, epsilon, z).clamp(least.clamp(1, most), most)
}

/// Occupied square cells of side `cell` of the points `picks` (indices, repeats
/// allowed, copies of one point together as resampling yields them).
pub(crate) fn occupied_cells(xs: &[f64], ys: &[f64], picks: &[usize], cell: f64) -> usize {
    let bins = CellBins::new(xs, ys, cell);
    distinct_cells(picks, bins.len(), |i| bins.bin_of(i))
}

/// Occupied pose cells (`cell_xy` × `cell_xy` × `cell_theta`) of the particles
/// `picks` (indices, repeats allowed) of a pose set.
pub(crate) fn occupied_pose_cells(
    xs: &[f64],
    ys: &[f64],
    ts: &[f64],
    picks: &[usize],
    cell_xy: f64,
    cell_theta: f64,
) -> usize {
    let cells = PoseCells::new(xs, ys, cell_xy, cell_theta);
    distinct_cells(picks, cells.len(), |i| cells.cell_of(i, ts[i]))
}

/// How many distinct cells (below `cells`) the picks fall in.
fn distinct_cells(picks: &[usize], cells: usize, cell_of: impl Fn(usize) -> usize) -> usize {
    let mut seen = vec![false; cells];
    let mut count = 0;
    let mut last = usize::MAX;
    for &i in picks {
        // Resampled picks come in index order, copies of one particle together.
        if i == last {
            continue;
        }
        last = i;
        let slot = &mut seen[cell_of(i)];
        count += usize::from(!*slot);
        *slot = true;
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fox 2003, Table 1's regime: the bound grows about linearly in the cells, and
    /// tighter ε or higher confidence ask for more particles.
    #[test]
    fn the_bound_grows_with_the_cells_and_the_demands() {
        // k = 10 cells, ε = 0.05, z = 2.326 (99 %): the χ² quantile χ²₉(0.99) is
        // 21.67, so n = 21.67 / (2 · 0.05) ≈ 217.
        let n = kld_sample_count(10, 0.05, 2.326);
        assert!((214..=220).contains(&n), "{n}");
        assert!(kld_sample_count(100, 0.05, 2.326) > 5 * n);
        assert!(kld_sample_count(10, 0.025, 2.326) > n);
        assert!(kld_sample_count(10, 0.05, 1.645) < n);
        assert_eq!(kld_sample_count(1, 0.05, 2.326), 1);
        assert_eq!(kld_sample_count(10, 0.0, 2.326), usize::MAX);
    }

    #[test]
    fn cells_are_counted_once_however_often_they_are_picked() {
        // Two poses 5 cm apart share a 0.1 m cell unless their headings differ by a
        // heading cell; the third is a metre away.
        let xs = [0.01, 0.06, 1.05];
        let ys = [0.02, 0.03, 0.02];
        let ts = [0.05, 0.06, 0.05];
        let cell_theta = std::f64::consts::TAU / 36.0;
        assert_eq!(
            occupied_pose_cells(&xs, &ys, &ts, &[0, 1, 1, 0], 0.1, cell_theta),
            1
        );
        assert_eq!(
            occupied_pose_cells(&xs, &ys, &ts, &[0, 1, 2], 0.1, cell_theta),
            2
        );
        let turned = [0.05, 0.05 + cell_theta, 0.05];
        assert_eq!(
            occupied_pose_cells(&xs, &ys, &turned, &[0, 1], 0.1, cell_theta),
            2
        );
    }
}
