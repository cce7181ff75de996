//! The search of the carpet for minima the filter lacks.

use super::*;

/// Ball starts of `FixProblem::search` along the carpet's length and width (cells
/// about 1 m wide on the 4-legged field: the loci's crossings lie further apart).
const SEARCH_GRID: (usize, usize) = (6, 4);

/// Most images per robot the search solves on: its minima are only where later
/// attempts start, and they solve there on every image.
const SEARCH_IMAGES_PER_ROBOT: usize = 5;

impl FixProblem {
    /// Whether no robot knows where it stands by itself (a pose prior, or an image
    /// with two landmarks): every pose then comes from one landmark's locus, and two
    /// robots' loci may cross twice (one robot that knows where it stands and sees
    /// the ball pins it).
    pub fn none_pinned(&self) -> bool {
        self.robots.iter().all(|r| !r.pinned)
    }

    /// The still ball solved from the centres of a `SEARCH_GRID` over `carpet` (on
    /// every k-th image, `SEARCH_IMAGES_PER_ROBOT`): the distinct minima (further
    /// apart than `separation_m`, the better kept), best first. All are kept: a
    /// minimum that fits badly on the thinned images may still start a solve on all
    /// of them that runs into a good one (dropping those beyond twice
    /// `max_chi2_per_dof` changed held-out placements, mostly for the worse).
    pub fn search(&self, carpet: &Rect, separation_m: f64) -> Vec<BallFix> {
        let thin = self.thinned(SEARCH_IMAGES_PER_ROBOT);
        let (nx, ny) = SEARCH_GRID;
        let mut found: Vec<BallFix> = Vec::new();
        for i in 0..nx {
            for j in 0..ny {
                let start = Vec2::new(
                    carpet.x_min + (i as f64 + 0.5) / nx as f64 * carpet.width(),
                    carpet.y_min + (j as f64 + 0.5) / ny as f64 * carpet.height(),
                );
                let Some(f) = thin.solve_with(start, Vec2::zeros(), Motion::Still, None) else {
                    continue;
                };
                match found
                    .iter_mut()
                    .find(|g| (g.position - f.position).norm() < separation_m)
                {
                    Some(g) if g.chi2 > f.chi2 => *g = f,
                    Some(_) => {}
                    None => found.push(f),
                }
            }
        }
        found.sort_by(|a, b| a.chi2.total_cmp(&b.chi2));
        found
    }

    /// The problem on every k-th of each robot's images (the newest kept), at most
    /// `most` of them: the same loci and minima, from fewer rows.
    fn thinned(&self, most: usize) -> Self {
        let robots = self
            .robots
            .iter()
            .map(|r| {
                let stride = r.images.len().div_ceil(most.max(1)).max(1);
                let mut images: Vec<ImageMeas> =
                    r.images.iter().rev().step_by(stride).cloned().collect();
                images.reverse();
                RobotMeas {
                    images,
                    prior: r.prior,
                    pinned: r.pinned,
                    start: r.start,
                    newest_ball: r.newest_ball,
                }
            })
            .collect();
        Self {
            flags: self.flags.clone(),
            posts: self.posts.clone(),
            params: self.params,
            robots,
            deceleration: self.deceleration,
        }
    }
}
