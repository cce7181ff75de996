//! What each robot's images measured, with their σ, and standing robots' images pooled.

use super::*;

/// What a measurement predicts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Target {
    Ball,
    FlagCentre(usize),
    FlagEdge(usize, bool),
    Post(usize, bool),
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Bearing {
    pub(super) target: Target,
    pub(super) z: f64,
    /// Own σ and gain on the image's common offset, rad.
    pub(super) sigma: f64,
    pub(super) gain: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum DistanceKind {
    /// The ball's (`width_derived`: read from its width, so its σ grows with d²).
    Ball { width_derived: bool },
    /// A client-measured beacon distance.
    Flag(usize),
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Distance {
    pub(super) kind: DistanceKind,
    pub(super) z: f64,
    /// Own σ of the relative residual, at the measured distance.
    pub(super) sigma: f64,
}

/// One image's measurements, or the mean of `count` images taken from one place
/// within `POOL_SPAN_S` that saw the same things (a standing robot), with the σ of
/// such a mean.
#[derive(Clone)]
pub(super) struct ImageMeas {
    pub(super) offset: Pose2,
    pub(super) dt_s: f64,
    pub(super) bearings: Vec<Bearing>,
    pub(super) distances: Vec<Distance>,
    /// When each image of a pool was taken (empty for a single image): a rolling
    /// ball's prediction for the pool is the mean of its predictions at these times,
    /// not the one at their mean time (a pool that spans a kick holds the ball both
    /// lying and rolling).
    pub(super) times: Vec<f64>,
}

impl ImageMeas {
    /// How many images it is the mean of.
    pub(super) fn count(&self) -> f64 {
        self.times.len().max(1) as f64
    }

    /// When its first image was taken.
    pub(super) fn first_dt_s(&self) -> f64 {
        self.times.first().copied().unwrap_or(self.dt_s)
    }

    /// Whether `other` was taken from the same place and saw the same things.
    fn poolable(&self, other: &ImageMeas) -> bool {
        let (a, b) = (&self.offset, &other.offset);
        (other.dt_s - self.first_dt_s()).abs() < POOL_SPAN_S
            && (a.x - b.x).abs() < 1e-4
            && (a.y - b.y).abs() < 1e-4
            && normalize_angle(a.theta - b.theta).abs() < 1e-4
            && self.bearings.len() == other.bearings.len()
            && self.distances.len() == other.distances.len()
            && self
                .bearings
                .iter()
                .zip(&other.bearings)
                .all(|(p, q)| p.target == q.target)
            && self
                .distances
                .iter()
                .zip(&other.distances)
                .all(|(p, q)| p.kind == q.kind)
    }

    /// Takes `other` into the mean.
    fn pool(&mut self, other: &ImageMeas) {
        let n = self.count() + other.count();
        let w = other.count() / n;
        if self.times.is_empty() {
            self.times.push(self.dt_s);
        }
        match other.times.as_slice() {
            [] => self.times.push(other.dt_s),
            times => self.times.extend_from_slice(times),
        }
        for (p, q) in self.bearings.iter_mut().zip(&other.bearings) {
            p.z = normalize_angle(p.z + w * normalize_angle(q.z - p.z));
        }
        for (p, q) in self.distances.iter_mut().zip(&other.distances) {
            p.z += w * (q.z - p.z);
        }
        self.dt_s += w * (other.dt_s - self.dt_s);
    }
}

/// Images pooled together span at most this, s: a rolling ball's velocity is in
/// how its images differ over the window, which one mean would lose.
const POOL_SPAN_S: f64 = 0.2;

/// Consecutive images from one place pooled into their means.
pub(super) fn pooled(images: Vec<ImageMeas>) -> Vec<ImageMeas> {
    let mut out: Vec<ImageMeas> = Vec::with_capacity(images.len());
    for im in images {
        match out.last_mut() {
            Some(last) if last.poolable(&im) => last.pool(&im),
            _ => out.push(im),
        }
    }
    out
}

pub(super) struct RobotMeas {
    pub(super) images: Vec<ImageMeas>,
    /// The prior's mean and the Cholesky factor of its inverse covariance (upper).
    pub(super) prior: Option<(Pose2, Matrix3<f64>)>,
    pub(super) start: Option<Pose2>,
    /// The newest ball percept, with its image's offset and time (the start poses
    /// put the ball where it was seen).
    pub(super) newest_ball: Option<(BallPercept, Pose2, f64)>,
    /// It has a prior or an image with two landmarks: it knows where it stands.
    pub(super) pinned: bool,
}

impl RobotMeas {
    /// Where the newest ball percept puts the ball with the robot's newest pose at
    /// `pose`, its percept, and when it was taken (s after the fix's time).
    pub(super) fn newest_ball_from(&self, pose: &Pose2) -> Option<(Vec2, BallPercept, f64)> {
        self.newest_ball.map(|(b, offset, dt_s)| {
            let image = pose.moved(&locus_field::geometry::Odometry {
                dx: offset.x,
                dy: offset.y,
                dtheta: offset.theta,
            });
            let seen = image.to_field(Vec2::new(b.bearing.cos(), b.bearing.sin()) * b.distance);
            (seen, b, dt_s)
        })
    }
}

/// σ of a relative distance residual (z/h − 1) measured at `z`, without the image's
/// common scale.
pub(super) fn distance_own_sigma(
    sm: &SensorModel,
    params: &BatchFixParams,
    kind: DistanceKind,
    z: f64,
) -> f64 {
    let s = match kind {
        DistanceKind::Ball { width_derived } => sm.ball_distance_sigma(z, width_derived),
        DistanceKind::Flag(_) => sm.flag.distance_sigma(z),
    } / z.max(1e-3);
    let common = params.distance_common_sigma;
    (s * s - common * common)
        .max((MIN_DISTANCE_SIGMA / z.max(1e-3)).powi(2))
        .sqrt()
}
