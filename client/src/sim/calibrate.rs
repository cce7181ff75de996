//! `locus sim calibrate`: measures the σ of single percepts and of percept relations
//! from simulated frames, as the paper measured its Table 1, and writes them as the
//! `[sensor_model]` of a server config file.

use crate::frames::{Pose, Vec2, normalize_angle};
use crate::noise::{ImageNoise, NoiseModel};
use crate::proto;
use locus_field::observation::{AiboCamera, distance_from_width, half_width};
use locus_field::sensor_model::{CameraSigma, PerceptSigma, SensorModel};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// σ at a reference distance, as the server's sensor model states them, with the
/// number of samples they were measured from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sigma {
    pub sigma: PerceptSigma,
    pub samples: usize,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub ball: Sigma,
    pub flag: Sigma,
    pub goal: Sigma,
    pub flag_ball: Sigma,
    pub goal_ball: Sigma,
    /// How distance noise grows with the distance: the edge σ measured from beacon
    /// widths, and the d² growth of the ball distance's σ fitted over 0.5–4.5 m.
    pub camera: CameraSigma,
}

impl Calibration {
    /// Each σ with its `[sensor_model]` section name.
    pub fn entries(&self) -> [(&'static str, Sigma); 5] {
        [
            ("ball", self.ball),
            ("flag", self.flag),
            ("goal", self.goal),
            ("flag_ball", self.flag_ball),
            ("goal_ball", self.goal_ball),
        ]
    }

    /// The calibration as the server's sensor model (σ floored so it validates).
    pub fn sensor_model(&self) -> SensorModel {
        let floored = |s: Sigma| PerceptSigma {
            distance_sigma_m: s.sigma.distance_sigma_m.max(1e-4),
            angle_sigma_rad: s.sigma.angle_sigma_rad.max(1e-5),
            ..s.sigma
        };
        SensorModel {
            ball: floored(self.ball),
            flag: floored(self.flag),
            goal: floored(self.goal),
            flag_ball: floored(self.flag_ball),
            goal_ball: floored(self.goal_ball),
            camera: self.camera,
        }
    }
}

fn sd(v: &[f64]) -> f64 {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt()
}

/// Relation σ are taken where the true relation distance is within this of the
/// reference (Table 1's 0.5 m), m.
const BIN_M: f64 = 0.15;

/// Measures everything from up to `frames` simulated images with random robot and ball
/// positions on the four-legged field's geometry (flag radius 0.05 m); images where
/// the ball or the flag would be outside the ERS-7's field of view are skipped.
pub fn calibrate(noise: NoiseModel, frames: usize, seed: u64) -> Calibration {
    let mut rng = StdRng::seed_from_u64(seed);
    let camera = AiboCamera::ers7();
    let flag = proto::Landmark {
        id: "flag".into(),
        position: Some(proto::Vec2 { x: 0.0, y: 0.0 }),
        radius: 0.05,
        ..Default::default()
    };
    // Robots stand at +x looking toward −x, so the post at −y is on their left.
    let goal = proto::Goal {
        id: "goal".into(),
        left_post: Some(proto::Vec2 { x: 0.0, y: -0.4 }),
        right_post: Some(proto::Vec2 { x: 0.0, y: 0.4 }),
        ..Default::default()
    };
    let (mut ball_d, mut ball_a, mut flag_d, mut flag_a, mut post_a) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut fb_d, mut fb_a, mut gb_d, mut gb_a) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // (true distance, error) of the ball distance, and the error of beacon widths, rad.
    let (mut ball_growth, mut width_err) = (Vec::new(), Vec::new());
    for _ in 0..frames {
        // A robot 0.5–4.5 m in front of the landmarks, looking at them.
        let (x, y) = (rng.random_range(0.5..4.5), rng.random_range(-1.0..1.0));
        let pose = Pose {
            x,
            y,
            theta: normalize_angle((-y).atan2(-x) + rng.random_range(-0.2..0.2)),
        };
        // The ball near the landmarks, so relation distances cover the reference.
        let (bx, by) = (rng.random_range(0.0..1.2), rng.random_range(-0.8..0.8));
        let (tb, td) = pose.observe(Vec2::new(bx, by));
        let (tfb, tfd) = pose.observe(Vec2::new(0.0, 0.0));
        // Only images in which the ERS-7 sees both: a percept outside the image is no
        // measurement of its noise.
        if !(camera.in_view(tb, 0.0) && camera.in_view(tfb, 0.0)) {
            continue;
        }
        let img = ImageNoise::new(noise, &mut rng);
        let b = img.ball(&pose, bx, by, &mut rng);
        ball_d.push(b.distance / td - 1.0);
        ball_growth.push((td, b.distance - td));
        ball_a.push(normalize_angle(b.bearing - tb));
        if let Some(f) = img.flag(&pose, &flag, &mut rng) {
            let fb = normalize_angle(
                f.right_bearing + 0.5 * normalize_angle(f.left_bearing - f.right_bearing),
            );
            let width = normalize_angle(f.left_bearing - f.right_bearing);
            width_err.push(width - 2.0 * half_width(flag.radius, tfd));
            let fd = f
                .distance
                .unwrap_or_else(|| distance_from_width(flag.radius, width));
            flag_d.push(fd / tfd - 1.0);
            flag_a.push(normalize_angle(fb - tfb));
            let true_rel = bx.hypot(by);
            if (true_rel - 0.5).abs() <= BIN_M {
                let d = (b.distance.powi(2) + fd * fd
                    - 2.0 * b.distance * fd * normalize_angle(b.bearing - fb).cos())
                .max(0.0)
                .sqrt();
                fb_d.push(d - true_rel);
                fb_a.push(normalize_angle((b.bearing - fb) - (tb - tfb)));
            }
        }
        if let Some(g) = img.goal(&pose, &goal, &mut rng) {
            let (tl, _) = pose.observe(Vec2::new(0.0, -0.4));
            if let Some(l) = g.left_post_bearing {
                post_a.push(normalize_angle(l - tl));
                let true_rel = bx.hypot(by + 0.4);
                if (true_rel - 0.5).abs() <= BIN_M {
                    gb_a.push(normalize_angle((b.bearing - l) - (tb - tl)));
                    gb_d.push(b.distance - td);
                }
            }
        }
    }
    let mk = |reference: f64, d: &[f64], a: &[f64], relative: bool| Sigma {
        sigma: PerceptSigma {
            reference_distance_m: reference,
            distance_sigma_m: if relative { sd(d) * reference } else { sd(d) },
            angle_sigma_rad: sd(a),
        },
        samples: a.len(),
    };
    // The ball distance's σ as its proportional and d² parts, in the form the server
    // uses: its σ at the reference distance, and the d² part's growth (which the server
    // applies to distances read from the ball's width, as the camera model's are).
    let (ball_proportional, ball_quadratic) = fit_growth(&ball_growth);
    let mut ball = mk(1.5, &ball_d, &ball_a, true);
    let reference = ball.sigma.reference_distance_m;
    ball.sigma.distance_sigma_m = ball_proportional.hypot(ball_quadratic * reference) * reference;
    let width_sigma = sd(&width_err);
    Calibration {
        ball,
        flag: mk(2.0, &flag_d, &flag_a, true),
        // Goals give bearings only; their distance σ keeps Table 1's value.
        goal: {
            let mut goal = mk(2.0, &[], &post_a, false);
            goal.sigma.distance_sigma_m = SensorModel::default().goal.distance_sigma_m;
            goal
        },
        flag_ball: mk(0.5, &fb_d, &fb_a, false),
        goal_ball: mk(0.5, &gb_d, &gb_a, false),
        camera: CameraSigma {
            // A width is the difference of two edges: σ_w = √2·σ_edge (the image's
            // common bearing offset cancels in it). Exact widths (Table 1's model,
            // whose flags send a measured distance) say nothing: keep the default.
            edge_sigma_rad: if width_sigma > 1e-6 {
                width_sigma / std::f64::consts::SQRT_2
            } else {
                CameraSigma::default().edge_sigma_rad
            },
            ball_distance_sigma_per_m2: ball_quadratic,
        },
    }
}

/// Fits σ²(d) = (a·d)² + (b·d²)² to (true distance, error) pairs: the variance in
/// 0.5 m bins, least squares in a² and b² (both kept ≥ 0). Returns (a, b).
pub fn fit_growth(samples: &[(f64, f64)]) -> (f64, f64) {
    const BIN: f64 = 0.5;
    let mut bins: Vec<Vec<f64>> = vec![Vec::new(); 10];
    for &(d, e) in samples {
        let i = (d / BIN) as usize;
        if let Some(b) = bins.get_mut(i) {
            b.push(e);
        }
    }
    // (d², d⁴, variance, weight) per bin with enough samples.
    let rows: Vec<(f64, f64, f64, f64)> = bins
        .iter()
        .enumerate()
        .filter(|(_, b)| b.len() >= 50)
        .map(|(i, b)| {
            let d = (i as f64 + 0.5) * BIN;
            let v = sd(b).powi(2);
            // Weigh by samples over the variance's own scale, so near bins count too.
            (d * d, d.powi(4), v, b.len() as f64 / (v * v).max(1e-12))
        })
        .collect();
    let fit_one = |col: fn(&(f64, f64, f64, f64)) -> f64| {
        let (num, den) = rows.iter().fold((0.0, 0.0), |(n, dd), r| {
            (n + r.3 * col(r) * r.2, dd + r.3 * col(r) * col(r))
        });
        if den > 0.0 { (num / den).max(0.0) } else { 0.0 }
    };
    let (s11, s12, s22, t1, t2) = rows.iter().fold((0.0, 0.0, 0.0, 0.0, 0.0), |acc, r| {
        (
            acc.0 + r.3 * r.0 * r.0,
            acc.1 + r.3 * r.0 * r.1,
            acc.2 + r.3 * r.1 * r.1,
            acc.3 + r.3 * r.0 * r.2,
            acc.4 + r.3 * r.1 * r.2,
        )
    });
    let det = s11 * s22 - s12 * s12;
    let (mut a2, mut b2) = if det.abs() > 1e-300 {
        ((t1 * s22 - t2 * s12) / det, (s11 * t2 - s12 * t1) / det)
    } else {
        (0.0, 0.0)
    };
    // A negative component means the other alone fits: refit with it alone.
    if a2 < 0.0 {
        (a2, b2) = (0.0, fit_one(|r| r.1));
    } else if b2 < 0.0 {
        (a2, b2) = (fit_one(|r| r.0), 0.0);
    }
    (a2.sqrt(), b2.sqrt())
}

/// The calibration as a server config file (`locus-server --config FILE`): the
/// `[sensor_model]` section serialized from the field crate's `SensorModel`, the type
/// the server reads it into.
pub fn to_toml(c: &Calibration, frames: usize, seed: u64) -> String {
    #[derive(serde::Serialize)]
    struct File {
        sensor_model: SensorModel,
    }
    let mut out = format!(
        "# Sensor model measured by `locus sim calibrate` from {frames} simulated images (seed {seed}).\n\
         # Distance σ scale with the distance from the reference; angles in rad.\n"
    );
    for (name, s) in c.entries() {
        out.push_str(&format!("# {name}: {} samples\n", s.samples));
    }
    let file = File {
        sensor_model: c.sensor_model(),
    };
    out.push_str(&toml::to_string(&file).unwrap_or_default());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_recovers_the_noise_model() {
        let c = calibrate(NoiseModel::default(), 20_000, 1);
        // Table 1's noise is proportional: no d² growth of the ball distance's σ.
        assert!(c.camera.ball_distance_sigma_per_m2 < 0.01, "{:?}", c.camera);
        // The default noise model matches Table 1 for single percepts.
        assert!(
            (c.ball.sigma.angle_sigma_rad - 0.015).abs() < 0.001,
            "{:?}",
            c.ball
        );
        assert!(
            (c.flag.sigma.angle_sigma_rad - 0.019).abs() < 0.001,
            "{:?}",
            c.flag
        );
        assert!(
            (c.ball.sigma.distance_sigma_m / 1.5 - 0.113).abs() < 0.01,
            "{:?}",
            c.ball
        );
        // Relations: the common image errors cancel in the angle difference.
        assert!(
            c.flag_ball.sigma.angle_sigma_rad < 0.009,
            "{:?}",
            c.flag_ball
        );
        assert!(c.flag_ball.samples > 500);
        assert!(
            c.goal_ball.samples > 500 && c.goal.samples > 10_000,
            "{:?}",
            c.goal_ball
        );
        assert!(
            (c.goal.sigma.angle_sigma_rad - 0.021).abs() < 0.001,
            "{:?}",
            c.goal
        );
        assert!(
            c.goal_ball.sigma.angle_sigma_rad < 0.01,
            "{:?}",
            c.goal_ball
        );
        // The file reads back into the sensor model the server parses it as.
        #[derive(serde::Deserialize)]
        struct File {
            sensor_model: SensorModel,
        }
        let text = to_toml(&c, 20_000, 1);
        let back: File = toml::from_str(&text).expect("the written file parses");
        assert_eq!(back.sensor_model, c.sensor_model());
        assert!(back.sensor_model.validate().is_ok());
    }

    #[test]
    fn growth_fit_recovers_known_proportional_and_quadratic_parts() {
        let mut rng = StdRng::seed_from_u64(3);
        let (a, b) = (0.05, 0.04);
        let samples: Vec<(f64, f64)> = (0..60_000)
            .map(|_| {
                let d: f64 = rng.random_range(0.5..4.5);
                let sigma = (a * d).hypot(b * d * d);
                let z: f64 =
                    rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                (d, sigma * z)
            })
            .collect();
        let (fa, fb) = fit_growth(&samples);
        assert!(
            (fa - a).abs() < 0.006 && (fb - b).abs() < 0.004,
            "{fa} {fb}"
        );
    }

    #[test]
    fn camera_noise_calibrates_to_an_edge_sigma_and_a_quadratic_ball_term() {
        let c = calibrate(NoiseModel::camera(), 20_000, 2);
        // The simulated camera: 0.3 px blur, then quantized to whole pixels, so an
        // edge is good to √(0.3² + 1/12) px of 0.0048 rad (± its per-kind bearing noise).
        let px = 56.9f64.to_radians() / 208.0;
        let edge = (0.09f64 + 1.0 / 12.0).sqrt() * px;
        let e = c.camera.edge_sigma_rad;
        assert!(e > 0.7 * edge && e < 2.0 * edge, "edge σ {e} vs {edge}");
        assert!(c.camera.ball_distance_sigma_per_m2 > 0.01, "{:?}", c.camera);
        assert!(c.sensor_model().validate().is_ok());
    }
}
