//! Simulated percept noise, correlated within one camera image as the paper found
//! (walking and head swing move everything in the image together).
//!
//! Each image draws one common bearing factor c ~ N(0, 1) and one common distance
//! factor s ~ N(0, 1). A percept of kind k gets the bearing error g_k·c + N(0, i_k) and
//! the distance factor 1 + a·s + N(0, j_k). The gains are chosen so that single
//! percepts have Table 1's σ (ball 0.015 rad, flag 0.019 rad, goal post 0.021 rad;
//! ball 11.3 %, flag 13.7 % of the distance) while the angle between two percepts of
//! one image is far more precise (ball–flag ≈ 0.007 rad against Table 1's 0.008).
//!
//! The camera model (`--noise camera`, the simulator's default, [`CameraNoise`]) instead
//! sees every edge as a real camera does: the true edge bearing plus the image's common bearing offset plus
//! a small blur (σ ≈ 0.3 px), quantized to the pixel grid of a pinhole camera
//! (u = f·tan(bearing − pan), f = (W/2)/tan(fov/2)). Flags send their two quantized
//! edges and no distance (the server derives it from the width, d = r/sin(w/2), so
//! its error grows ~ d²/r); the ball's bearing is its quantized centre and its
//! distance comes from its quantized width, times the image's common distance scale;
//! goal posts are quantized bearings.

use crate::frames::{Pose, Vec2, normalize_angle};
use crate::proto;
use locus_field::observation::{distance_from_width, edges, half_width};
use locus_proto::convert;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Which percept noise the simulator draws (`locus sim --noise`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseKind {
    /// Table 1's σ, correlated within an image; flags send a measured distance (the
    /// paper's experiments).
    Table1,
    /// Quantized to the ERS-7's pixels; flag distance only from the edge width: error
    /// that grows with distance as a real camera's does, hence the default.
    #[default]
    Camera,
}

impl NoiseKind {
    pub fn name(self) -> &'static str {
        match self {
            NoiseKind::Table1 => "table1",
            NoiseKind::Camera => "camera",
        }
    }

    /// The model of this kind with every σ scaled by `scale` (1: as measured).
    pub fn model(self, scale: f64) -> NoiseModel {
        let m = match self {
            NoiseKind::Table1 => NoiseModel::default(),
            NoiseKind::Camera => NoiseModel::camera(),
        };
        m.scaled(scale)
    }
}

/// A pinhole camera's pixel grid and blur, for the camera noise model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraNoise {
    /// Image width, px, over the horizontal opening angle `fov_rad`.
    pub width_px: f64,
    pub fov_rad: f64,
    /// σ of the edge position before quantization, px.
    pub blur_px: f64,
}

impl CameraNoise {
    /// The ERS-7: 208 px over 56.9°, blur 0.3 px.
    pub fn ers7() -> Self {
        Self {
            width_px: 208.0,
            fov_rad: 56.9f64.to_radians(),
            blur_px: 0.3,
        }
    }

    /// Focal length, px: (W/2)/tan(fov/2).
    pub fn focal_px(&self) -> f64 {
        0.5 * self.width_px / (0.5 * self.fov_rad).tan()
    }

    /// The bearing of the centre of the pixel that an edge at `bearing` (shifted by
    /// `shift_px` of blur) falls into, with the head panned by `pan`.
    pub fn quantize(&self, bearing: f64, pan: f64, shift_px: f64) -> f64 {
        let f = self.focal_px();
        let a = normalize_angle(bearing - pan).clamp(-1.5, 1.5);
        let u = f * a.tan() + shift_px;
        normalize_angle(pan + ((u.floor() + 0.5) / f).atan())
    }

    /// σ of one quantized edge bearing, rad (blur and a uniform pixel error), at
    /// `bearing` with the head panned by `pan`.
    pub fn edge_sigma_rad(&self, bearing: f64, pan: f64) -> f64 {
        let f = self.focal_px();
        let u = f * normalize_angle(bearing - pan).clamp(-1.5, 1.5).tan();
        (1.0 / 12.0 + self.blur_px * self.blur_px).sqrt() * f / (f * f + u * u)
    }

    /// One pixel at the image centre, rad.
    pub fn pixel_rad(&self) -> f64 {
        1.0 / self.focal_px()
    }
}

/// Gains of the correlated noise model (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Common bearing gain and independent bearing σ, rad, per percept kind.
    pub ball_bearing: (f64, f64),
    pub flag_bearing: (f64, f64),
    pub goal_bearing: (f64, f64),
    /// Common relative distance σ (shared by all percepts of an image).
    pub distance_common: f64,
    /// Independent relative distance σ of the ball and of a flag.
    pub ball_distance: f64,
    pub flag_distance: f64,
    /// Odometry: relative σ of translation and rotation per step, and a heading drift
    /// per metre travelled (rad/m), constant over a run.
    pub odometry_translation: f64,
    pub odometry_rotation: f64,
    /// Some: the camera model — edges quantized to these pixels; the independent
    /// bearing σ and the independent distance σ above are then not used (the pixel
    /// grid and its blur take their place), the common gains are.
    pub camera: Option<CameraNoise>,
}

/// Table 1's model (`--noise table1`). The simulator's default is the camera model
/// (`NoiseKind::default()`, `NoiseModel::camera()`); this default stays the Table-1
/// one, which the odometry of every drive and the paper's experiments use.
impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            ball_bearing: (0.0145, 0.00384),
            flag_bearing: (0.0185, 0.00433),
            goal_bearing: (0.0205, 0.00456),
            distance_common: 0.10,
            ball_distance: 0.053,
            flag_distance: 0.093,
            odometry_translation: 0.05,
            odometry_rotation: 0.05,
            camera: None,
        }
    }
}

impl NoiseModel {
    /// No noise at all.
    pub fn exact() -> Self {
        Self {
            ball_bearing: (0.0, 0.0),
            flag_bearing: (0.0, 0.0),
            goal_bearing: (0.0, 0.0),
            distance_common: 0.0,
            ball_distance: 0.0,
            flag_distance: 0.0,
            odometry_translation: 0.0,
            odometry_rotation: 0.0,
            camera: None,
        }
    }

    /// The camera model: Table 1's common gains, the ERS-7's pixel grid.
    pub fn camera() -> Self {
        Self {
            camera: Some(CameraNoise::ers7()),
            ..Self::default()
        }
    }

    pub fn kind(&self) -> NoiseKind {
        if self.camera.is_some() {
            NoiseKind::Camera
        } else {
            NoiseKind::Table1
        }
    }

    /// Every σ times `k` (the camera's pixels k times as large).
    pub fn scaled(mut self, k: f64) -> Self {
        let s = |v: &mut (f64, f64)| *v = (v.0 * k, v.1 * k);
        s(&mut self.ball_bearing);
        s(&mut self.flag_bearing);
        s(&mut self.goal_bearing);
        self.distance_common *= k;
        self.ball_distance *= k;
        self.flag_distance *= k;
        self.odometry_translation *= k;
        self.odometry_rotation *= k;
        if let Some(c) = &mut self.camera {
            c.width_px /= k.max(1e-9);
        }
        self
    }
}

/// The common errors of one image.
#[derive(Debug, Clone, Copy)]
pub struct ImageNoise {
    model: NoiseModel,
    bearing: f64,
    distance: f64,
    /// Head pan of this image (the camera model's pixel grid turns with it), rad.
    pan: f64,
    /// Radius of the ball, m (the camera model measures its width).
    ball_radius: f64,
}

fn normal(rng: &mut impl Rng, sigma: f64) -> f64 {
    if sigma <= 0.0 {
        return 0.0;
    }
    let z: f64 = StandardNormal.sample(rng);
    z * sigma
}

impl ImageNoise {
    /// Draws the common errors of a new image.
    pub fn new(model: NoiseModel, rng: &mut impl Rng) -> Self {
        Self {
            model,
            bearing: normal(rng, 1.0),
            distance: normal(rng, 1.0),
            pan: 0.0,
            ball_radius: 0.042,
        }
    }

    /// This image taken with the head panned by `pan`, of a ball of `ball_radius`
    /// (ignored unless positive).
    pub fn at(mut self, pan: f64, ball_radius: f64) -> Self {
        self.pan = pan;
        if ball_radius > 0.0 {
            self.ball_radius = ball_radius;
        }
        self
    }

    /// The common bearing offset of this image for percepts of a kind with `gain`.
    fn common_bearing(&self, (gain, _): (f64, f64)) -> f64 {
        gain * self.bearing
    }

    /// A quantized edge: true bearing plus the common offset, blurred, on the grid.
    fn edge(&self, c: &CameraNoise, bearing: f64, rng: &mut impl Rng) -> f64 {
        c.quantize(bearing, self.pan, normal(rng, c.blur_px))
    }

    /// Left and right edge of a cylinder of `radius` at (`b`, `d`) as the camera sees
    /// them: each quantized, at least one pixel apart.
    fn camera_edges(
        &self,
        c: &CameraNoise,
        b: f64,
        d: f64,
        radius: f64,
        common: f64,
        rng: &mut impl Rng,
    ) -> (f64, f64) {
        let half = (radius / d).min(0.99).asin();
        let l = self.edge(c, b + common + half, rng);
        let r = self.edge(c, b + common - half, rng);
        let w = normalize_angle(l - r).max(c.pixel_rad());
        (normalize_angle(r + w), r)
    }

    fn bearing_error(&self, (gain, own): (f64, f64), rng: &mut impl Rng) -> f64 {
        gain * self.bearing + normal(rng, own)
    }

    fn distance_factor(&self, own: f64, rng: &mut impl Rng) -> f64 {
        (1.0 + self.model.distance_common * self.distance + normal(rng, own)).max(0.2)
    }

    pub fn ball(&self, pose: &Pose, x: f64, y: f64, rng: &mut impl Rng) -> proto::BallPercept {
        let (b, d) = pose.observe(Vec2::new(x, y));
        if let Some(c) = &self.model.camera {
            let common = self.common_bearing(self.model.ball_bearing);
            let (l, r) = self.camera_edges(c, b, d, self.ball_radius, common, rng);
            let w = normalize_angle(l - r);
            return proto::BallPercept {
                bearing: normalize_angle(r + 0.5 * w),
                distance: distance_from_width(self.ball_radius, w)
                    * (1.0 + self.model.distance_common * self.distance).max(0.2),
                distance_from_width: true,
            };
        }
        proto::BallPercept {
            bearing: normalize_angle(b + self.bearing_error(self.model.ball_bearing, rng)),
            distance: d * self.distance_factor(self.model.ball_distance, rng),
            distance_from_width: false,
        }
    }

    /// A flag with noisy centre bearing, its true angular width, and a measured distance.
    pub fn flag(
        &self,
        pose: &Pose,
        landmark: &proto::Landmark,
        rng: &mut impl Rng,
    ) -> Option<proto::FlagPercept> {
        landmark.position?;
        let (b, d) = pose.observe(convert::point(landmark.position));
        if d <= landmark.radius * 1.5 {
            return None;
        }
        if let Some(c) = &self.model.camera {
            let common = self.common_bearing(self.model.flag_bearing);
            let (left_bearing, right_bearing) =
                self.camera_edges(c, b, d, landmark.radius, common, rng);
            return Some(proto::FlagPercept {
                landmark_id: landmark.id.clone(),
                left_bearing,
                right_bearing,
                distance: None,
            });
        }
        let b = b + self.bearing_error(self.model.flag_bearing, rng);
        let (left_bearing, right_bearing) = edges(b, half_width(landmark.radius, d));
        Some(proto::FlagPercept {
            landmark_id: landmark.id.clone(),
            left_bearing,
            right_bearing,
            distance: Some(d * self.distance_factor(self.model.flag_distance, rng)),
        })
    }

    /// A goal's post bearings, each with the common and its own error.
    pub fn goal(
        &self,
        pose: &Pose,
        goal: &proto::Goal,
        rng: &mut impl Rng,
    ) -> Option<proto::GoalPercept> {
        let (l, r) = (goal.left_post?, goal.right_post?);
        let (tl, tr) = (
            pose.observe(Vec2::new(l.x, l.y)).0,
            pose.observe(Vec2::new(r.x, r.y)).0,
        );
        let (bl, br) = if let Some(c) = &self.model.camera {
            let common = self.common_bearing(self.model.goal_bearing);
            (
                self.edge(c, tl + common, rng),
                self.edge(c, tr + common, rng),
            )
        } else {
            (
                tl + self.bearing_error(self.model.goal_bearing, rng),
                tr + self.bearing_error(self.model.goal_bearing, rng),
            )
        };
        if normalize_angle(bl - br) <= 0.0 {
            return None;
        }
        Some(proto::GoalPercept {
            goal_id: goal.id.clone(),
            left_post_bearing: Some(normalize_angle(bl)),
            right_post_bearing: Some(normalize_angle(br)),
        })
    }
}

/// The odometry a robot reports for a true motion: relative noise per step.
pub fn noisy_odometry(
    model: &NoiseModel,
    truth: proto::Odometry,
    rng: &mut impl Rng,
) -> proto::Odometry {
    let t = truth.dx.hypot(truth.dy);
    let st = model.odometry_translation * t;
    let sr = model.odometry_rotation * truth.dtheta.abs() + 0.5 * model.odometry_rotation * t;
    proto::Odometry {
        dx: truth.dx + normal(rng, st),
        dy: truth.dy + normal(rng, st),
        dtheta: normalize_angle(truth.dtheta + normal(rng, sr)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn sd(v: &[f64]) -> f64 {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn single_and_difference_sigmas_match_table_one() {
        let mut rng = StdRng::seed_from_u64(9);
        let pose = Pose {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        };
        let flag = proto::Landmark {
            id: "f".into(),
            position: Some(proto::Vec2 { x: 2.0, y: 0.3 }),
            radius: 0.05,
            ..Default::default()
        };
        let (tb, _) = pose.observe(Vec2::new(1.5, -0.2));
        let (tf, _) = pose.observe(Vec2::new(2.0, 0.3));
        let (mut eb, mut ef, mut ed) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..20_000 {
            let img = ImageNoise::new(NoiseModel::default(), &mut rng);
            let b = img.ball(&pose, 1.5, -0.2, &mut rng);
            let f = img.flag(&pose, &flag, &mut rng).unwrap();
            let fb = 0.5 * (f.left_bearing + f.right_bearing);
            eb.push(b.bearing - tb);
            ef.push(fb - tf);
            ed.push((b.bearing - fb) - (tb - tf));
        }
        assert!((sd(&eb) - 0.015).abs() < 0.001, "ball {}", sd(&eb));
        assert!((sd(&ef) - 0.019).abs() < 0.001, "flag {}", sd(&ef));
        assert!(sd(&ed) < 0.0085, "difference {}", sd(&ed));
    }

    /// The camera model's flag distance (from the quantized width) has the σ that
    /// propagating the width σ gives: d²·σ_w/(2r).
    #[test]
    fn camera_flag_distance_error_grows_with_the_square_of_the_distance() {
        let mut rng = StdRng::seed_from_u64(11);
        let model = NoiseModel::camera();
        let cam = model.camera.unwrap();
        let r = 0.05;
        let flag = proto::Landmark {
            id: "f".into(),
            position: Some(proto::Vec2 { x: 0.0, y: 0.0 }),
            radius: r,
            ..Default::default()
        };
        for d in [1.5, 3.9] {
            // Looking at the flag from `d`, slightly off the image centre.
            let pose = Pose {
                x: -d,
                y: 0.0,
                theta: 0.1,
            };
            let mut err = Vec::new();
            for _ in 0..20_000 {
                let img = ImageNoise::new(model, &mut rng);
                let f = img.flag(&pose, &flag, &mut rng).unwrap();
                assert!(f.distance.is_none());
                let w = normalize_angle(f.left_bearing - f.right_bearing);
                err.push(distance_from_width(r, w) - d);
            }
            let sigma_w = 2f64.sqrt() * cam.edge_sigma_rad(-0.1, 0.0);
            let expected = d * d * sigma_w / (2.0 * r);
            let got = sd(&err);
            assert!(
                (got / expected - 1.0).abs() < 0.2,
                "at {d} m: σ {got:.4} m, propagated {expected:.4} m"
            );
        }
    }

    /// The camera sizes the ball by its width and says so; Table 1's model measures.
    #[test]
    fn camera_balls_say_their_distance_came_from_the_width() {
        let mut rng = StdRng::seed_from_u64(3);
        let pose = Pose::new(0.0, 0.0, 0.0);
        for (model, sized) in [(NoiseModel::camera(), true), (NoiseModel::default(), false)] {
            let img = ImageNoise::new(model, &mut rng);
            assert_eq!(
                img.ball(&pose, 2.0, 0.1, &mut rng).distance_from_width,
                sized
            );
        }
    }

    #[test]
    fn camera_edges_lie_on_pixel_centres_and_scaling_shrinks_the_pixels() {
        let c = CameraNoise::ers7();
        let f = c.focal_px();
        assert!((f - 191.9).abs() < 0.2, "f {f}");
        let q = c.quantize(0.1, 0.0, 0.0);
        let u = f * q.tan();
        assert!((u - u.floor() - 0.5).abs() < 1e-9);
        assert!((q - 0.1).abs() <= 0.5 / f);
        let fine = NoiseKind::Camera.model(0.01).camera.unwrap();
        assert!((fine.pixel_rad() - 0.01 * c.pixel_rad()).abs() < 1e-12);
        assert_eq!(NoiseKind::Table1.model(1.0), NoiseModel::default());
    }
}
