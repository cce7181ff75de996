//! Planar geometry in the field and robot frames (SI units, angles in (−π, π]).

use nalgebra::Vector2;
use std::f64::consts::{PI, TAU};

/// A point or vector in metres.
pub type Vec2 = Vector2<f64>;

/// Wraps an angle into (−π, π].
pub fn normalize_angle(angle: f64) -> f64 {
    let mut a = angle.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

/// `normalize_angle` for an angle in (−2π, 2π], such as the difference of two wrapped
/// angles or a wrapped angle plus a small turn: one conditional wrap, no remainder.
#[inline]
pub fn wrap_once(a: f64) -> f64 {
    if a > PI {
        a - TAU
    } else if a <= -PI {
        a + TAU
    } else {
        a
    }
}

/// Motion in the robot frame of the previous pose: translate by (dx, dy), then turn by dtheta.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Odometry {
    pub dx: f64,
    pub dy: f64,
    pub dtheta: f64,
}

impl Odometry {
    /// Length of the translation, m.
    pub fn translation(&self) -> f64 {
        self.dx.hypot(self.dy)
    }
}

/// A pose in the field frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x, self.y)
    }

    /// The pose after moving by `odometry` (expressed in this pose's robot frame).
    pub fn moved(&self, odometry: &Odometry) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: self.x + c * odometry.dx - s * odometry.dy,
            y: self.y + s * odometry.dx + c * odometry.dy,
            theta: normalize_angle(self.theta + odometry.dtheta),
        }
    }

    /// A robot-frame point expressed in the field frame.
    pub fn to_field(&self, robot_point: Vec2) -> Vec2 {
        let (s, c) = self.theta.sin_cos();
        Vec2::new(
            self.x + c * robot_point.x - s * robot_point.y,
            self.y + s * robot_point.x + c * robot_point.y,
        )
    }

    /// A field-frame point expressed in this pose's robot frame.
    pub fn to_robot(&self, field_point: Vec2) -> Vec2 {
        let (s, c) = self.theta.sin_cos();
        let d = field_point - self.position();
        Vec2::new(c * d.x + s * d.y, -s * d.x + c * d.y)
    }

    /// Bearing (robot frame, counter-clockwise positive) and distance of a field point
    /// seen from this pose.
    pub fn observe(&self, field_point: Vec2) -> (f64, f64) {
        let p = self.to_robot(field_point);
        (p.y.atan2(p.x), p.norm())
    }

    /// Bearing (robot frame) of a field point seen from this pose.
    pub fn bearing_to(&self, field_point: Vec2) -> f64 {
        let p = self.to_robot(field_point);
        p.y.atan2(p.x)
    }

    /// The odometry that takes `self` to `other`.
    pub fn odometry_to(&self, other: &Pose2) -> Odometry {
        let d = self.to_robot(other.position());
        Odometry {
            dx: d.x,
            dy: d.y,
            dtheta: normalize_angle(other.theta - self.theta),
        }
    }
}

/// An axis-aligned rectangle in the field frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rect {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

impl Rect {
    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }
    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.x_min && p.x <= self.x_max && p.y >= self.y_min && p.y <= self.y_max
    }
    pub fn centre(&self) -> Vec2 {
        Vec2::new(
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_angle_wraps_into_half_open_interval() {
        assert!((normalize_angle(PI) - PI).abs() < 1e-12);
        assert!((normalize_angle(-PI) - PI).abs() < 1e-12);
        assert!((normalize_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((normalize_angle(-5.0 * TAU + 0.3) - 0.3).abs() < 1e-9);
    }

    #[test]
    fn moved_and_odometry_to_are_inverse() {
        let a = Pose2::new(1.0, -0.5, 2.5);
        let odo = Odometry {
            dx: 0.3,
            dy: -0.1,
            dtheta: 1.2,
        };
        let b = a.moved(&odo);
        let back = a.odometry_to(&b);
        assert!((back.dx - odo.dx).abs() < 1e-12);
        assert!((back.dy - odo.dy).abs() < 1e-12);
        assert!((back.dtheta - odo.dtheta).abs() < 1e-12);
    }

    #[test]
    fn bearing_is_counter_clockwise_positive() {
        let robot = Pose2::new(0.0, 0.0, 0.0);
        assert!((robot.bearing_to(Vec2::new(0.0, 1.0)) - PI / 2.0).abs() < 1e-12);
        let turned = Pose2::new(1.0, 1.0, PI / 2.0);
        // Straight ahead of a robot facing +y.
        assert!(turned.bearing_to(Vec2::new(1.0, 3.0)).abs() < 1e-12);
        let p = turned.to_field(Vec2::new(2.0, 0.0));
        assert!((p - Vec2::new(1.0, 3.0)).norm() < 1e-12);
    }
}
