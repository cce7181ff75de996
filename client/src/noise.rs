//! Simulated percept noise, correlated within one camera image as the paper found
//! (walking and head swing move everything in the image together).
//!
//! Each image draws one common bearing factor c ~ N(0, 1) and one common distance
//! factor s ~ N(0, 1). A percept of kind k gets the bearing error g_k·c + N(0, i_k) and
//! the distance factor 1 + a·s + N(0, j_k). The gains are chosen so that single
//! percepts have Table 1's σ (ball 0.015 rad, flag 0.019 rad, goal post 0.021 rad;
//! ball 11.3 %, flag 13.7 % of the distance) while the angle between two percepts of
//! one image is far more precise (ball–flag ≈ 0.007 rad against Table 1's 0.008).

use crate::frames::{Pose, Vec2, normalize_angle};
use crate::proto;
use locus_field::observation::{edges, half_width};
use locus_proto::convert;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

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
}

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
        }
    }
}

/// The common errors of one image.
#[derive(Debug, Clone, Copy)]
pub struct ImageNoise {
    model: NoiseModel,
    bearing: f64,
    distance: f64,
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
        }
    }

    fn bearing_error(&self, (gain, own): (f64, f64), rng: &mut impl Rng) -> f64 {
        gain * self.bearing + normal(rng, own)
    }

    fn distance_factor(&self, own: f64, rng: &mut impl Rng) -> f64 {
        (1.0 + self.model.distance_common * self.distance + normal(rng, own)).max(0.2)
    }

    pub fn ball(&self, pose: &Pose, x: f64, y: f64, rng: &mut impl Rng) -> proto::BallPercept {
        let (b, d) = pose.observe(Vec2::new(x, y));
        proto::BallPercept {
            bearing: normalize_angle(b + self.bearing_error(self.model.ball_bearing, rng)),
            distance: d * self.distance_factor(self.model.ball_distance, rng),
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
        let bl =
            pose.observe(Vec2::new(l.x, l.y)).0 + self.bearing_error(self.model.goal_bearing, rng);
        let br =
            pose.observe(Vec2::new(r.x, r.y)).0 + self.bearing_error(self.model.goal_bearing, rng);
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
}
