//! A Kalman track of the ball model's dominant mode: position and velocity.
//!
//! Why: the particle filter finds *where* the ball may be (several modes, loci), but a
//! few hundred particles spread over four dimensions almost never carry a velocity
//! that matches a rolling ball, and still particles re-injected at each frame's loci
//! keep up with it well enough to win. The track fits a rolling-ball motion to one
//! position fix per frame — the point nearest the mode that best satisfies that
//! frame's relations, with the information the relations give about it — so its
//! velocity is a least-squares estimate over many frames. The ball model reports it
//! and draws the velocities of new particles from it.

use crate::ball::relations::Relation;
use locus_field::geometry::Vec2;
use locus_field::motion::roll;
use nalgebra::{Matrix2, Matrix4, SymmetricEigen, Vector4};

/// Step of the numerical derivatives of a frame's cost, m.
const STEP_M: f64 = 0.02;
/// Prior information added to every fix (1/m²): a fix along a direction the frame
/// says nothing about (one circle's tangent) stays where it started, σ 1 m.
const PRIOR_INFO: f64 = 1.0;
/// Regularization of a Newton step (1/m²).
const STEP_REGULARIZATION: f64 = 1e-3;
/// Newton steps of a fix.
const NEWTON_STEPS: usize = 2;
/// Largest Newton step of a fix, m.
const MAX_STEP_M: f64 = 0.3;
/// Relations from one image share their noise, so a fix is less certain than their
/// product of likelihoods says.
const IMAGE_CORRELATION_INFLATION: f64 = 2.0;
/// Innovation gate (squared Mahalanobis distance) of a fix.
const GATE_Z2: f64 = 16.0;
/// A track is rolling when its speed exceeds this many σ of the speed.
const MOVING_SIGMAS: f64 = 3.0;
/// Velocity σ of a new track, m/s.
const INITIAL_SPEED_SIGMA: f64 = 1.0;

/// The best point near `start` for one frame's relations and its information matrix
/// (inverse covariance), from two Newton steps on the frame's robust cost.
pub fn position_fix(relations: &[Relation], start: Vec2) -> (Vec2, Matrix2<f64>) {
    let cost = |p: Vec2| -> f64 { relations.iter().map(|r| r.cost(p)).sum() };
    let mut p = start;
    let mut info = Matrix2::identity() * PRIOR_INFO;
    for _ in 0..NEWTON_STEPS {
        let (g, h) = derivatives(&cost, p);
        let h = positive_part(h);
        info = h + Matrix2::identity() * PRIOR_INFO;
        // The step itself barely regularized, so the fix is not pulled toward `start`.
        let Some(inv) = (h + Matrix2::identity() * STEP_REGULARIZATION).try_inverse() else {
            break;
        };
        let mut step = -(inv * g);
        let len = step.norm();
        if len > MAX_STEP_M {
            step *= MAX_STEP_M / len;
        }
        p += step;
    }
    (p, info / IMAGE_CORRELATION_INFLATION)
}

/// Central-difference gradient and Hessian of `f` at `p`.
fn derivatives(f: &impl Fn(Vec2) -> f64, p: Vec2) -> (Vec2, Matrix2<f64>) {
    let h = STEP_M;
    let (ex, ey) = (Vec2::new(h, 0.0), Vec2::new(0.0, h));
    let c = f(p);
    let (xp, xm, yp, ym) = (f(p + ex), f(p - ex), f(p + ey), f(p - ey));
    let (pp, pm, mp, mm) = (
        f(p + ex + ey),
        f(p + ex - ey),
        f(p - ex + ey),
        f(p - ex - ey),
    );
    let g = Vec2::new((xp - xm) / (2.0 * h), (yp - ym) / (2.0 * h));
    let hxx = (xp - 2.0 * c + xm) / (h * h);
    let hyy = (yp - 2.0 * c + ym) / (h * h);
    let hxy = (pp - pm - mp + mm) / (4.0 * h * h);
    (g, Matrix2::new(hxx, hxy, hxy, hyy))
}

/// The symmetric matrix with its negative eigenvalues set to zero (a numerical
/// Hessian of a truncated cost need not be positive).
fn positive_part(m: Matrix2<f64>) -> Matrix2<f64> {
    let e = SymmetricEigen::new(m);
    let d = Matrix2::from_diagonal(
        &e.eigenvalues
            .map(|l| if l.is_finite() { l.max(0.0) } else { 0.0 }),
    );
    e.eigenvectors * d * e.eigenvectors.transpose()
}

/// Kalman filter over (x, y, vx, vy) with rolling deceleration and white-noise
/// acceleration.
#[derive(Debug, Clone)]
pub struct BallTrack {
    state: Vector4<f64>,
    cov: Matrix4<f64>,
    time_us: u64,
    /// Fixes applied since the track (re)started.
    updates: u32,
    initialized: bool,
    /// Consecutive updates with the dominant mode away from the track.
    away: u32,
}

/// The track restarts at the dominant mode once the mode has been away this many
/// consecutive updates (the dominant mode of a particle set can flicker to another
/// cluster for a frame or two).
const AWAY_UPDATES: u32 = 8;

impl Default for BallTrack {
    fn default() -> Self {
        Self {
            state: Vector4::zeros(),
            cov: Matrix4::identity(),
            time_us: 0,
            updates: 0,
            initialized: false,
            away: 0,
        }
    }
}

impl BallTrack {
    /// Position and velocity, if the track has had `min_updates` fixes.
    pub fn estimate(&self, min_updates: u32) -> Option<(Vec2, Vec2)> {
        (self.initialized && self.updates >= min_updates).then(|| {
            (
                Vec2::new(self.state[0], self.state[1]),
                Vec2::new(self.state[2], self.state[3]),
            )
        })
    }

    /// Whether the track is confidently rolling: speed above three σ of itself.
    pub fn moving(&self) -> bool {
        let v = Vec2::new(self.state[2], self.state[3]);
        let speed = v.norm();
        if !self.initialized || speed < 1e-9 {
            return false;
        }
        let u = v / speed;
        let cov = self.cov.fixed_view::<2, 2>(2, 2);
        let var = (u.transpose() * cov * u)[0];
        speed > MOVING_SIGMAS * var.max(0.0).sqrt()
    }

    pub fn started(&self) -> bool {
        self.initialized
    }

    /// Velocity mean and covariance, once initialized.
    pub fn velocity(&self) -> Option<(Vec2, Matrix2<f64>)> {
        self.initialized.then(|| {
            (
                Vec2::new(self.state[2], self.state[3]),
                self.cov.fixed_view::<2, 2>(2, 2).into_owned(),
            )
        })
    }

    /// The predicted position at `time_us` (the track's own if earlier).
    fn predict(&mut self, time_us: u64, decel: f64, accel_sigma: f64) {
        if time_us <= self.time_us {
            return;
        }
        let dt = ((time_us - self.time_us) as f64 * 1e-6).min(2.0);
        let s = &self.state;
        let (x, y, vx, vy) = roll(s[0], s[1], s[2], s[3], dt, decel);
        self.state = Vector4::new(x, y, vx, vy);
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let q = accel_sigma * accel_sigma;
        let (q11, q12, q22) = (q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt);
        let mut qm = Matrix4::zeros();
        for a in 0..2 {
            qm[(a, a)] = q11;
            qm[(a, a + 2)] = q12;
            qm[(a + 2, a)] = q12;
            qm[(a + 2, a + 2)] = q22;
        }
        self.cov = f * self.cov * f.transpose() + qm;
        self.time_us = time_us;
    }

    fn restart(&mut self, at: Vec2, time_us: u64) {
        self.state = Vector4::new(at.x, at.y, 0.0, 0.0);
        let s2 = INITIAL_SPEED_SIGMA * INITIAL_SPEED_SIGMA;
        self.cov = Matrix4::from_diagonal(&Vector4::new(0.04, 0.04, s2, s2));
        self.time_us = time_us;
        self.updates = 0;
        self.away = 0;
        self.initialized = true;
    }

    /// Applies one frame captured at `time_us`: predicts, takes the frame's fix near
    /// the track (restarting at `mode` when the particle filter's dominant mode has
    /// stayed more than `lost_m` away from the track), and updates.
    pub fn update(
        &mut self,
        relations: &[Relation],
        time_us: u64,
        mode: Vec2,
        lost_m: f64,
        decel: f64,
        accel_sigma: f64,
    ) {
        if !self.initialized {
            self.restart(mode, time_us);
        }
        self.predict(time_us, decel, accel_sigma);
        let predicted = Vec2::new(self.state[0], self.state[1]);
        if (predicted - mode).norm() > lost_m {
            self.away += 1;
            if self.away >= AWAY_UPDATES {
                self.restart(mode, time_us);
            }
        } else {
            self.away = 0;
        }
        let start = Vec2::new(self.state[0], self.state[1]);
        let (z, info) = position_fix(relations, start);
        let Some(r) = info.try_inverse() else {
            return;
        };
        let p_pp = self.cov.fixed_view::<2, 2>(0, 0).into_owned();
        let Some(s_inv) = (p_pp + r).try_inverse() else {
            return;
        };
        let nu = z - start;
        if (nu.transpose() * s_inv * nu)[0] > GATE_Z2 {
            return;
        }
        let ph = self.cov.fixed_view::<4, 2>(0, 0).into_owned();
        let k = ph * s_inv;
        let new_state = self.state + k * nu;
        let new_cov = self.cov - k * ph.transpose();
        if new_state.iter().all(|v| v.is_finite()) && new_cov.iter().all(|v| v.is_finite()) {
            self.state = new_state;
            self.cov = 0.5 * (new_cov + new_cov.transpose());
            self.updates = self.updates.saturating_add(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ball::relations::{Locus, SigmaGrowth};

    fn point(p: Vec2, sigma: f64) -> Relation {
        Relation {
            locus: Locus::Point(p),
            sigma,
        }
    }

    #[test]
    fn fix_of_two_circles_is_their_crossing_and_of_one_circle_stays_on_the_tangent() {
        // Circles around (0, 0) and (2.5, 0) through (1, 1); they cross again at (1, -1).
        let truth = Vec2::new(1.0, 1.0);
        let c1 = Vec2::new(0.0, 0.0);
        let c2 = Vec2::new(2.5, 0.0);
        let rel = |c: Vec2| Relation {
            locus: Locus::Circle {
                centre: c,
                radius: (truth - c).norm(),
                growth: SigmaGrowth::constant(0.1),
                viewpoint: None,
            },
            sigma: 0.1,
        };
        let (p, info) = position_fix(&[rel(c1), rel(c2)], Vec2::new(1.1, 0.85));
        assert!((p - truth).norm() < 0.01, "{p:?}");
        assert!(info.determinant() > 100.0);
        // One circle: the fix moves onto the circle, not along it.
        let start = Vec2::new(0.0, 1.2);
        let (p, info) = position_fix(&[rel(c1)], start);
        assert!((p.norm() - truth.norm()).abs() < 0.01, "{p:?}");
        assert!((p.x - start.x).abs() < 0.01, "{p:?}");
        let e = SymmetricEigen::new(info);
        assert!(e.eigenvalues.min() <= PRIOR_INFO);
    }

    #[test]
    fn track_finds_the_velocity_of_a_rolling_ball() {
        let decel = 0.4;
        let start = (0.0, 0.0, 0.8, -0.3);
        let mut track = BallTrack::default();
        for k in 0..60u64 {
            let t = k as f64 / 60.0;
            let (x, y, _, _) = roll(start.0, start.1, start.2, start.3, t, decel);
            let p = Vec2::new(x, y);
            // Noise-free fixes; the track must find the velocity from them.
            track.update(&[point(p, 0.08)], k * 16_667, p, 0.5, decel, 0.5);
        }
        let (_, v) = track.estimate(10).expect("track");
        let (_, _, vx, vy) = roll(start.0, start.1, start.2, start.3, 59.0 / 60.0, decel);
        assert!(
            (v - Vec2::new(vx, vy)).norm() < 0.05,
            "{v:?} vs ({vx}, {vy})"
        );
    }
}
