//! How a ball rolls: straight on, slowed by a constant deceleration (rolling friction)
//! until it stops. The server's ball model predicts with this and the simulator moves
//! its true ball with it, so both share one law of motion; the unit tests below check
//! it against hand-computed answers.

/// Position and velocity after `dt` s of rolling with constant deceleration `a`
/// (negative `dt` retrodicts a moving ball).
#[inline]
pub fn roll(x: f64, y: f64, vx: f64, vy: f64, dt: f64, a: f64) -> (f64, f64, f64, f64) {
    // A still ball (most particles) without a square root; speeds are far from
    // overflow, so no libm hypot either.
    if vx == 0.0 && vy == 0.0 {
        return (x, y, 0.0, 0.0);
    }
    let s = (vx * vx + vy * vy).sqrt();
    if s <= 1e-9 {
        return (x, y, 0.0, 0.0);
    }
    let (ux, uy) = (vx / s, vy / s);
    if dt >= 0.0 {
        let t = if a > 0.0 { dt.min(s / a) } else { dt };
        let d = s * t - 0.5 * a * t * t;
        let s2 = (s - a * t).max(0.0);
        (x + ux * d, y + uy * d, ux * s2, uy * s2)
    } else {
        let t = -dt;
        let d = s * t + 0.5 * a * t * t;
        let s2 = s + a * t;
        (x - ux * d, y - uy * d, ux * s2, uy * s2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rolling_stops_under_friction_and_retrodicts() {
        let (x, y, vx, vy) = roll(0.0, 0.0, 1.0, 0.0, 1.0, 0.4);
        assert!((x - 0.8).abs() < 1e-12 && y == 0.0);
        assert!((vx - 0.6).abs() < 1e-12 && vy == 0.0);
        let (bx, _, bvx, _) = roll(x, y, vx, vy, -1.0, 0.4);
        assert!(bx.abs() < 1e-12 && (bvx - 1.0).abs() < 1e-12);
        // 1 m/s stops after 2.5 s having covered 1.25 m.
        let (x, _, vx, _) = roll(0.0, 0.0, 1.0, 0.0, 10.0, 0.4);
        assert!((x - 1.25).abs() < 1e-12 && vx == 0.0);
        // Diagonal: 0.5 m/s along (3, 4)/5 stops after 1.25 s, 0.3125 m on.
        let (x, y, vx, vy) = roll(1.0, 1.0, 0.3, 0.4, 5.0, 0.4);
        assert!((x - (1.0 + 0.3125 * 0.6)).abs() < 1e-12);
        assert!((y - (1.0 + 0.3125 * 0.8)).abs() < 1e-12);
        assert!(vx == 0.0 && vy == 0.0);
    }
}
