//! The whitened residual rows of each image, their derivatives, and the cost.

use super::*;

/// One residual row: its derivatives by the unknowns it depends on (the ball's
/// `BALL`, then its robot's x, y, θ) and, last, the residual itself.
pub(super) type Row = [f64; ROW];
const ROW: usize = BALL + 4;
pub(super) const RESIDUAL: usize = ROW - 1;

/// Appends `raw` whitened by the covariance diag(σ²) + g·gᵀ: D^{-1/2}r − β(uᵀD^{-1/2}r)u
/// with u = D^{-1/2}g and β = (1 − 1/√(1+|u|²))/|u|², whose square is its inverse.
/// Linear, so each derivative column is whitened like the residual; columns before
/// `first` are left zero (a cost needs only the residual's).
fn whiten_rows(raw: &[Row], sigma: &[f64], gain: &[f64], first: usize, out: &mut Vec<Row>) {
    let a: f64 = gain.iter().zip(sigma).map(|(g, s)| (g / s).powi(2)).sum();
    let beta = if a > 1e-12 {
        (1.0 - 1.0 / (1.0 + a).sqrt()) / a
    } else {
        0.0
    };
    let mut dot = [0.0; ROW];
    for ((row, g), s) in raw.iter().zip(gain).zip(sigma) {
        let w = g / (s * s);
        for (d, v) in dot.iter_mut().zip(row).skip(first) {
            *d += v * w;
        }
    }
    for ((row, g), s) in raw.iter().zip(gain).zip(sigma) {
        let mut w = [0.0; ROW];
        for ((o, v), d) in w.iter_mut().zip(row).zip(&dot).skip(first) {
            *o = v / s - beta * d * g / s;
        }
        out.push(w);
    }
}

/// The mean of `row` over a pool's images taken at `times`, each with the ball where
/// `path` has it then: the pool's measurements are their images' means, so its
/// prediction is theirs (exact for a bearing, to first order in the ball's motion
/// within the pool for a relative distance).
fn mean_over_times(
    g: &ImageGeometry,
    path: &BallPath,
    times: &[f64],
    row: impl Fn(&ImageGeometry) -> Row,
) -> Row {
    let mut sum = [0.0; ROW];
    let mut at = *g;
    for &t in times {
        at.ball = path.at(t);
        at.ball_by = path.at_by_unknowns(t);
        for (s, v) in sum.iter_mut().zip(row(&at)) {
            *s += v;
        }
    }
    sum.map(|s| s / times.len() as f64)
}

/// A ball row of image `im` seen from `g`: for a pool on a rolling path the mean over
/// its images' times (`mean_over_times`), else the row at `g`.
fn ball_row(
    g: &ImageGeometry,
    path: &BallPath,
    im: &ImageMeas,
    row: impl Fn(&ImageGeometry) -> Row,
) -> Row {
    if path.motion.rolls() && !im.times.is_empty() {
        mean_over_times(g, path, &im.times, row)
    } else {
        row(g)
    }
}

/// Where one image was taken and where the ball was then, with their derivatives.
#[derive(Clone, Copy)]
struct ImageGeometry {
    at: Vec2,
    theta: f64,
    /// ∂ of the image's position by the robot's heading.
    at_by_theta: Vec2,
    ball: Vec2,
    /// ∂ of the ball's position by the ball's unknowns.
    ball_by: [Vec2; BALL],
}

impl ImageGeometry {
    /// Bearing to `q` from where the image was taken, its ∂ by that position, and
    /// q − a. Bearing atan2(q − a) − θ: ∂ by a is (dy, −dx)/|d|², by q the opposite,
    /// by θ −1 (the residual z − prediction has the opposite signs).
    fn towards(&self, q: Vec2) -> (f64, Vec2, Vec2) {
        let d = q - self.at;
        let d2 = d.norm_squared().max(1e-12);
        let by_a = Vec2::new(d.y, -d.x) / d2;
        (normalize_angle(d.y.atan2(d.x) - self.theta), by_a, d)
    }

    /// A raw row from a residual's gradient by the image's position (`by_at`), by
    /// the ball's position when it depends on it (`by_ball`), and by the image's
    /// heading.
    fn row(&self, residual: f64, by_at: Vec2, by_ball: Vec2, by_theta: f64) -> Row {
        let mut row = [0.0; ROW];
        for (k, d) in self.ball_by.iter().enumerate() {
            row[k] = by_ball.dot(d);
        }
        row[BALL] = by_at.x;
        row[BALL + 1] = by_at.y;
        row[BALL + 2] = by_at.dot(&self.at_by_theta) + by_theta;
        row[RESIDUAL] = residual;
        row
    }
}

/// One beacon's centre bearing and half width in one image (`bearing_row`).
#[derive(Debug, Clone, Copy)]
struct BeaconEdges {
    flag: usize,
    centre: f64,
    by_a: Vec2,
    half: f64,
    half_by_a: Vec2,
}

/// Which of a robot's rows to take: every `stride`-th image from the newest, with
/// or without the ball's, with or without their derivatives.
#[derive(Debug, Clone, Copy)]
pub(super) struct Selection {
    pub(super) stride: usize,
    pub(super) ball: bool,
    pub(super) derivatives: bool,
}

impl Selection {
    /// Every row with its derivatives, for a Gauss–Newton step.
    pub(super) const STEP: Self = Self {
        stride: 1,
        ball: true,
        derivatives: true,
    };
    /// Every row's residual, for a cost.
    pub(super) const COST: Self = Self {
        stride: 1,
        ball: true,
        derivatives: false,
    };
}

/// Scratch space of one image's raw rows and their σ.
#[derive(Default)]
pub(super) struct Scratch {
    raw: Vec<Row>,
    sigma: Vec<f64>,
    gain: Vec<f64>,
}

impl Scratch {
    fn clear(&mut self) {
        self.raw.clear();
        self.sigma.clear();
        self.gain.clear();
    }

    fn push(&mut self, row: Row, sigma: f64, gain: f64) {
        self.raw.push(row);
        self.sigma.push(sigma);
        self.gain.push(gain);
    }
}

impl FixProblem {
    /// The raw row of bearing `m`'s residual in an image taken at `g`.
    fn bearing_row(&self, m: &Bearing, g: &ImageGeometry, edges: &mut Option<BeaconEdges>) -> Row {
        let (prediction, by_at, by_ball) = match m.target {
            Target::Ball => {
                let (b, by_a, _) = g.towards(g.ball);
                (b, by_a, -by_a)
            }
            Target::FlagCentre(i) => {
                let (b, by_a, _) = g.towards(self.flags[i].0);
                (b, by_a, Vec2::zeros())
            }
            Target::FlagEdge(i, left) => {
                // A beacon's two edges come one after the other: its centre's
                // bearing and half width once for both.
                let e = match edges {
                    Some(e) if e.flag == i => *e,
                    _ => *edges.insert(self.beacon_edges(i, g)),
                };
                if left {
                    (e.centre + e.half, e.by_a + e.half_by_a, Vec2::zeros())
                } else {
                    (e.centre - e.half, e.by_a - e.half_by_a, Vec2::zeros())
                }
            }
            Target::Post(goal, left) => {
                let (l, r) = self.posts[goal];
                let (b, by_a, _) = g.towards(if left { l } else { r });
                (b, by_a, Vec2::zeros())
            }
        };
        g.row(normalize_angle(m.z - prediction), -by_at, -by_ball, 1.0)
    }

    /// Beacon `i`'s centre bearing and half angular width seen from `g`, with their
    /// derivatives by the image's position.
    fn beacon_edges(&self, i: usize, g: &ImageGeometry) -> BeaconEdges {
        let (centre, radius) = self.flags[i];
        let (b, by_a, d) = g.towards(centre);
        let dist = d.norm().max(1e-6);
        let rho = radius / dist;
        // Half the beacon's angular width, asin(r/D): ∂ by a is
        // r·d / (D³·√(1 − ρ²)) (none where it is clamped).
        let (half, half_by_a) = if rho < 0.999 {
            (
                rho.asin(),
                d * (radius / (dist.powi(3) * (1.0 - rho * rho).sqrt())),
            )
        } else {
            (0.999f64.asin(), Vec2::zeros())
        };
        BeaconEdges {
            flag: i,
            centre: b,
            by_a,
            half,
            half_by_a,
        }
    }

    /// The raw row of distance `m`'s relative residual z/h − 1 in an image taken at
    /// `g`: ∂ by a is z·d/h³, by the ball's position the opposite.
    fn distance_row(&self, m: &Distance, g: &ImageGeometry) -> Row {
        let (q, ball) = match m.kind {
            DistanceKind::Ball { .. } => (g.ball, true),
            DistanceKind::Flag(i) => (self.flags[i].0, false),
        };
        let d = q - g.at;
        let n = d.norm();
        let h = n.max(1e-3);
        let by_at = if n > 1e-3 {
            d * (m.z / h.powi(3))
        } else {
            Vec2::zeros()
        };
        let by_ball = if ball { -by_at } else { Vec2::zeros() };
        g.row(m.z / h - 1.0, by_at, by_ball, 0.0)
    }

    /// Appends robot `r`'s whitened rows at its newest pose `pose` and the ball on
    /// `path`, of the images and measurements `select` takes.
    pub(super) fn robot_rows(
        &self,
        r: usize,
        pose: &Pose2,
        path: &BallPath,
        select: Selection,
        scratch: &mut Scratch,
        out: &mut Vec<Row>,
    ) {
        let robot = &self.robots[r];
        let first = if select.derivatives { 0 } else { RESIDUAL };
        let (s, c) = pose.theta.sin_cos();
        for im in robot.images.iter().rev().step_by(select.stride.max(1)) {
            let o = im.offset.position();
            let g = ImageGeometry {
                at: pose.to_field(o),
                theta: pose.theta + im.offset.theta,
                at_by_theta: Vec2::new(-s * o.x - c * o.y, c * o.x - s * o.y),
                ball: path.at(im.dt_s),
                ball_by: path.at_by_unknowns(im.dt_s),
            };
            // A pool of n images: its mean's σ are 1/√n of one image's.
            let own = 1.0 / im.count().sqrt();
            scratch.clear();
            let mut edges = None;
            for m in im
                .bearings
                .iter()
                .filter(|m| select.ball || m.target != Target::Ball)
            {
                let row = if m.target == Target::Ball {
                    ball_row(&g, path, im, |g| self.bearing_row(m, g, &mut None))
                } else {
                    self.bearing_row(m, &g, &mut edges)
                };
                scratch.push(row, m.sigma * own, m.gain * own);
            }
            whiten_rows(&scratch.raw, &scratch.sigma, &scratch.gain, first, out);
            scratch.clear();
            for m in im
                .distances
                .iter()
                .filter(|m| select.ball || !matches!(m.kind, DistanceKind::Ball { .. }))
            {
                let row = if matches!(m.kind, DistanceKind::Ball { .. }) {
                    ball_row(&g, path, im, |g| self.distance_row(m, g))
                } else {
                    self.distance_row(m, &g)
                };
                scratch.push(row, m.sigma * own, self.params.distance_common_sigma * own);
            }
            whiten_rows(&scratch.raw, &scratch.sigma, &scratch.gain, first, out);
        }
        if let Some((p0, u)) = &robot.prior {
            let d = nalgebra::Vector3::new(
                pose.x - p0.x,
                pose.y - p0.y,
                normalize_angle(pose.theta - p0.theta),
            );
            let w = u * d;
            for i in 0..3 {
                let mut row = [0.0; ROW];
                for j in 0..3 {
                    row[BALL + j] = u[(i, j)];
                }
                row[RESIDUAL] = w[i];
                out.push(row);
            }
        }
    }

    /// Robot `r`'s χ² over the rows `select` takes, and their number.
    pub(super) fn robot_cost(
        &self,
        r: usize,
        pose: &Pose2,
        path: &BallPath,
        select: Selection,
        scratch: &mut Scratch,
        buf: &mut Vec<Row>,
    ) -> (f64, usize) {
        buf.clear();
        self.robot_rows(r, pose, path, select, scratch, buf);
        (buf.iter().map(|row| row[RESIDUAL].powi(2)).sum(), buf.len())
    }

    pub(super) fn pose_of(x: &DVector<f64>, r: usize) -> Pose2 {
        Pose2::new(x[BALL + 3 * r], x[BALL + 1 + 3 * r], x[BALL + 2 + 3 * r])
    }

    pub(super) fn cost(
        &self,
        x: &DVector<f64>,
        motion: Motion,
        scratch: &mut Scratch,
        buf: &mut Vec<Row>,
    ) -> f64 {
        let path = BallPath::from_unknowns(x, self.deceleration, motion);
        (0..self.robots.len())
            .map(|r| {
                self.robot_cost(
                    r,
                    &Self::pose_of(x, r),
                    &path,
                    Selection::COST,
                    scratch,
                    buf,
                )
                .0
            })
            .sum()
    }
}
