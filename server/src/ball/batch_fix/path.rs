//! The ball's path over the window: lying still, rolling to a stop, or kicked within it.

use super::*;

/// How the ball moved over the window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Motion {
    /// Lying still.
    Still,
    /// Rolling at a constant deceleration to a stop (and lying there after it).
    Rolling,
    /// Lying still until kicked this many seconds before the fix's time (its newest
    /// image's), then rolling like `Rolling`: a window that spans a kick holds both.
    KickedBefore(f64),
}

impl Motion {
    pub(super) fn rolls(self) -> bool {
        self != Motion::Still
    }

    /// The time the path is evaluated at for an image `dt_s` after the newest one:
    /// a kicked ball lay where the kick found it before the kick.
    fn moving_time(self, dt_s: f64) -> f64 {
        match self {
            Motion::KickedBefore(s) => dt_s.max(-s),
            _ => dt_s,
        }
    }
}

/// The ball over the window: lying still, or rolling at a constant deceleration to
/// a stop (and lying there after it), from the start of the window or from a kick.
/// C¹ in its unknowns, so the solver can move a rolling ball to a stopped one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BallPath {
    pub(super) stop: Vec2,
    pub(super) heading: f64,
    pub(super) stop_in_s: f64,
    pub(super) deceleration: f64,
    pub(super) motion: Motion,
}

impl BallPath {
    pub(super) fn from_unknowns(x: &DVector<f64>, deceleration: f64, motion: Motion) -> Self {
        Self {
            stop: Vec2::new(x[0], x[1]),
            heading: x[2],
            stop_in_s: x[3],
            deceleration,
            motion,
        }
    }

    /// Where the ball was (is) `dt_s` after the time the fix was solved for.
    pub(crate) fn at(&self, dt_s: f64) -> Vec2 {
        if !self.motion.rolls() {
            return self.stop;
        }
        let r = (self.stop_in_s - self.motion.moving_time(dt_s)).max(0.0);
        let (s, c) = self.heading.sin_cos();
        self.stop - Vec2::new(c, s) * (0.5 * self.deceleration * r * r)
    }

    /// Where a kicked ball lay before its kick.
    pub(crate) fn kicked_from(&self) -> Option<Vec2> {
        match self.motion {
            Motion::KickedBefore(s) => Some(self.at(-s)),
            _ => None,
        }
    }

    /// ∂ of `at(dt_s)` by the stop point's x and y, the heading and the stop time.
    pub(super) fn at_by_unknowns(&self, dt_s: f64) -> [Vec2; BALL] {
        let r = (self.stop_in_s - self.motion.moving_time(dt_s)).max(0.0);
        if !self.motion.rolls() || r == 0.0 {
            return [Vec2::x(), Vec2::y(), Vec2::zeros(), Vec2::zeros()];
        }
        let (s, c) = self.heading.sin_cos();
        let k = 0.5 * self.deceleration;
        [
            Vec2::x(),
            Vec2::y(),
            Vec2::new(s, -c) * (k * r * r),
            -Vec2::new(c, s) * (2.0 * k * r),
        ]
    }
}
