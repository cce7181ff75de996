//! What a robot at a pose sees, exactly: bearings and distances of field points, the
//! edges of a beacon, the posts of a goal, and whether a point is inside the camera's
//! field of view. The simulator adds noise to these; the server's filters predict
//! percepts with the same formulas; tests take their truth from here.

use crate::geometry::{Pose2, normalize_angle};
use crate::map::{Goal, Landmark};

/// Half the angle a cylinder of radius `radius` spans at `distance` (> radius):
/// asin(r / d).
#[inline]
pub fn half_width(radius: f64, distance: f64) -> f64 {
    (radius / distance).asin()
}

/// Distance to a cylinder of radius `r` that spans the angular width `w`: r / sin(w/2),
/// the inverse of `2 · half_width`.
pub fn distance_from_width(radius: f64, width: f64) -> f64 {
    radius / (0.5 * width).sin()
}

/// The bearings of the left and right edge of a beacon with centre bearing `bearing`
/// and half angular width `half` (the left edge has the larger bearing).
pub fn edges(bearing: f64, half: f64) -> (f64, f64) {
    (
        normalize_angle(bearing + half),
        normalize_angle(bearing - half),
    )
}

/// What a beacon looks like from a pose: its edges and its distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlagView {
    pub left_bearing: f64,
    pub right_bearing: f64,
    pub bearing: f64,
    pub distance: f64,
}

/// The exact view of a beacon; `None` from inside its cylinder.
pub fn flag_view(pose: &Pose2, landmark: &Landmark) -> Option<FlagView> {
    let (bearing, distance) = pose.observe(landmark.pos());
    if distance <= landmark.radius {
        return None;
    }
    let (left_bearing, right_bearing) = edges(bearing, half_width(landmark.radius, distance));
    Some(FlagView {
        left_bearing,
        right_bearing,
        bearing,
        distance,
    })
}

/// The exact bearings of a goal's left and right post.
pub fn goal_post_bearings(pose: &Pose2, goal: &Goal) -> (f64, f64) {
    (pose.observe(goal.left()).0, pose.observe(goal.right()).0)
}

/// The Aibo ERS-7 camera of the percept-relations paper: opening angles, resolution,
/// and how far percepts reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AiboCamera {
    pub horizontal_fov_rad: f64,
    pub vertical_fov_rad: f64,
    pub width_px: u32,
    pub height_px: u32,
    /// Beyond this a percept is too small to be seen, m.
    pub range_m: f64,
    /// Nearer than this the ball is below the image, m.
    pub min_ball_distance_m: f64,
}

impl AiboCamera {
    /// The ERS-7: 56.9° × 45.2°, 208 × 160 pixels.
    pub fn ers7() -> Self {
        Self {
            horizontal_fov_rad: 56.9f64.to_radians(),
            vertical_fov_rad: 45.2f64.to_radians(),
            width_px: 208,
            height_px: 160,
            range_m: 4.5,
            min_ball_distance_m: 0.1,
        }
    }

    /// Whether a robot-frame bearing is inside the image with the head panned by `pan`.
    pub fn in_view(&self, bearing: f64, pan: f64) -> bool {
        normalize_angle(bearing - pan).abs() <= self.horizontal_fov_rad / 2.0
    }
}

impl Default for AiboCamera {
    fn default() -> Self {
        Self::ers7()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets::four_legged_2005;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn a_beacon_seen_head_on_has_symmetric_edges_and_its_width_gives_its_distance() {
        let map = four_legged_2005();
        let beacon = &map.landmarks[0]; // (1.35, 1.95), r = 0.05
        // Straight below it, facing +y: 1.95 m ahead.
        let pose = Pose2::new(1.35, 0.0, FRAC_PI_2);
        let v = flag_view(&pose, beacon).expect("outside the cylinder");
        assert!(v.bearing.abs() < 1e-12 && (v.distance - 1.95).abs() < 1e-12);
        assert!((v.left_bearing + v.right_bearing).abs() < 1e-12);
        assert!((v.left_bearing - (0.05f64 / 1.95).asin()).abs() < 1e-12);
        let d = distance_from_width(beacon.radius, v.left_bearing - v.right_bearing);
        assert!((d - 1.95).abs() < 1e-9);
        assert!(flag_view(&Pose2::new(1.35, 1.95, 0.0), beacon).is_none());
    }

    #[test]
    fn goal_posts_from_the_centre_and_the_field_of_view() {
        let map = four_legged_2005();
        // From the centre facing the sky-blue goal, posts at (2.7, ±0.4).
        let (l, r) = goal_post_bearings(&Pose2::new(0.0, 0.0, 0.0), &map.goals[0]);
        assert!((l - (0.4f64).atan2(2.7)).abs() < 1e-12 && (r + l).abs() < 1e-12);
        let cam = AiboCamera::ers7();
        assert!(cam.in_view(0.49, 0.0) && !cam.in_view(0.5, 0.0));
        assert!(cam.in_view(1.0, 0.8) && !cam.in_view(-0.3, 0.3));
    }
}
