//! The frontal camera of a border-line robot (Marando, Piaggio & Scalzo §3.1): turned
//! 90° so the image's long side (320 px) runs along the world vertical, for the best
//! resolution in depth. Pinhole with one radial distortion coefficient.
//!
//! Frames: robot x forward, y left, z up, origin on the floor below the camera.
//! Image: `u` 0..width from the top of the view (far) to the bottom (near), `v`
//! 0..height from the left of the view to the right; pixel (u, v) covers
//! [u, u+1) × [v, v+1).

use serde::{Deserialize, Serialize};

/// A camera model: mounting, optics and image size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Camera {
    /// Height of the optical centre above the floor, m.
    pub height_m: f64,
    /// Downward pitch of the optical axis, rad.
    pub tilt_rad: f64,
    /// Focal length, px.
    pub focal_px: f64,
    /// Radial distortion: distorted = undistorted·(1 + k1·r²), r in focal units.
    pub k1: f64,
    /// Pixels along the world vertical (the image's long side) and across.
    pub width: usize,
    pub height: usize,
}

impl Default for Camera {
    /// A camera on top of a Pioneer-sized robot: 0.6 m high, pitched 31° down, so the
    /// view reaches from ~0.3 m in front of the robot up to the horizon.
    fn default() -> Self {
        Self {
            height_m: 0.6,
            tilt_rad: 31f64.to_radians(),
            focal_px: 260.0,
            k1: -0.12,
            width: 320,
            height: 240,
        }
    }
}

/// A direction in the robot frame.
pub type Ray = [f64; 3];

impl Camera {
    fn axes(&self) -> (Ray, Ray, Ray) {
        let (s, c) = self.tilt_rad.sin_cos();
        // Optical axis, image-down and image-right directions in the robot frame.
        ([c, 0.0, -s], [-s, 0.0, -c], [0.0, -1.0, 0.0])
    }

    /// Undistorted normalized coordinates of an image point (fixed-point inversion of
    /// the radial model; converges for the mild distortion of a real lens).
    pub fn undistort(&self, u: f64, v: f64) -> (f64, f64) {
        let (ad, bd) = (
            (u - self.width as f64 / 2.0) / self.focal_px,
            (v - self.height as f64 / 2.0) / self.focal_px,
        );
        let (mut a, mut b) = (ad, bd);
        for _ in 0..8 {
            let f = 1.0 + self.k1 * (a * a + b * b);
            (a, b) = (ad / f, bd / f);
        }
        (a, b)
    }

    /// The viewing ray through image point (u, v) (pixel centres at +0.5).
    pub fn ray(&self, u: f64, v: f64) -> Ray {
        let (a, b) = self.undistort(u, v);
        let (c, d, r) = self.axes();
        [
            c[0] + a * d[0] + b * r[0],
            c[1] + a * d[1] + b * r[1],
            c[2] + a * d[2] + b * r[2],
        ]
    }

    /// The floor point (robot frame) seen at image point (u, v); None at or above the
    /// horizon.
    pub fn floor_point(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let r = self.ray(u, v);
        (r[2] < -1e-9).then(|| {
            let t = self.height_m / -r[2];
            (t * r[0], t * r[1])
        })
    }

    /// Where a point of the robot frame appears in the image, if in front of the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        let q = [p[0], p[1], p[2] - self.height_m];
        let (c, d, r) = self.axes();
        let dot = |x: Ray| q[0] * x[0] + q[1] * x[1] + q[2] * x[2];
        let forward = dot(c);
        if forward <= 1e-9 {
            return None;
        }
        let (a, b) = (dot(d) / forward, dot(r) / forward);
        let f = 1.0 + self.k1 * (a * a + b * b);
        Some((
            self.width as f64 / 2.0 + self.focal_px * a * f,
            self.height as f64 / 2.0 + self.focal_px * b * f,
        ))
    }

    /// Bearing (robot frame, rad, left positive) of image point (u, v).
    pub fn bearing(&self, u: f64, v: f64) -> f64 {
        let r = self.ray(u, v);
        r[1].atan2(r[0])
    }
}

/// The calibrated look-up table of the paper: for every scanned column and every
/// pixel edge along it, the floor point in the robot frame (perspective inversion
/// after lens-distortion correction), so extraction does no trigonometry.
#[derive(Debug, Clone)]
pub struct FloorTable {
    /// Scanned columns (image `v` of each).
    columns: Vec<usize>,
    edges: usize,
    points: Vec<Option<(f32, f32)>>,
}

impl FloorTable {
    /// The table for every `column_step`-th column, at pixel edges u = 0..=width and
    /// the column's centre.
    pub fn new(camera: &Camera, column_step: usize) -> Self {
        let columns: Vec<usize> = (0..camera.height).step_by(column_step.max(1)).collect();
        let edges = camera.width + 1;
        let mut points = Vec::with_capacity(columns.len() * edges);
        for &v in &columns {
            for u in 0..edges {
                points.push(
                    camera
                        .floor_point(u as f64, v as f64 + 0.5)
                        .map(|(x, y)| (x as f32, y as f32)),
                );
            }
        }
        Self {
            columns,
            edges,
            points,
        }
    }

    pub fn columns(&self) -> &[usize] {
        &self.columns
    }

    /// Floor point of pixel edge `u` in scanned column number `k`.
    pub fn point(&self, k: usize, u: usize) -> Option<(f64, f64)> {
        self.points
            .get(k * self.edges + u)
            .copied()
            .flatten()
            .map(|(x, y)| (x as f64, y as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_and_floor_inversion_agree() {
        let cam = Camera::default();
        for &(x, y) in &[(0.8, 0.0), (1.5, 0.4), (3.0, -0.9), (2.2, 0.7)] {
            let (u, v) = cam.project([x, y, 0.0]).expect("in front");
            assert!(u > 0.0 && u < 320.0 && v > 0.0 && v < 240.0, "({u}, {v})");
            let (fx, fy) = cam.floor_point(u, v).expect("below horizon");
            assert!((fx - x).abs() < 1e-6 && (fy - y).abs() < 1e-6, "{fx} {fy}");
        }
        // The top of the image looks at or above the horizon; the centre row ahead.
        assert!(cam.floor_point(0.0, 120.0).is_none());
        let (x, y) = cam.floor_point(160.0, 120.0).unwrap();
        assert!((x - 0.6 / 31f64.to_radians().tan()).abs() < 1e-9 && y.abs() < 1e-9);
        // The left edge of the centre row: the tilt shortens the ray's forward part.
        let (_, b) = cam.undistort(160.0, 0.0);
        let expected = (-b).atan2(31f64.to_radians().cos());
        assert!((cam.bearing(160.0, 0.0) - expected).abs() < 1e-9);
        assert!(expected > 0.4, "{expected}");
    }

    #[test]
    fn the_table_matches_the_camera() {
        let cam = Camera::default();
        let t = FloorTable::new(&cam, 2);
        assert_eq!(t.columns().len(), 120);
        let (x, y) = t.point(30, 250).unwrap();
        let (ex, ey) = cam.floor_point(250.0, 60.5).unwrap();
        assert!((x - ex).abs() < 1e-5 && (y - ey).abs() < 1e-5);
    }
}
