//! Measurement noise of single percepts and of percept relations.
//!
//! Defaults are Table 1 of Göhring & Burkhard: the σ of a distance was measured at one
//! reference distance and is scaled in proportion to the distance here; angle σ are
//! absolute. The server config can override any entry (`[sensor_model.ball]` …).
//!
//! How the relation rows are used: their angle σ is the σ of the angle between ball
//! and landmark in one image. The σ of a relation's locus distance is derived by error
//! propagation from the single-percept rows (see `relations`); the relation rows'
//! distance σ are the measured values that propagation reproduces (about 0.2 m in the
//! paper's setup), kept so that calibration can be compared with them.

use serde::{Deserialize, Serialize};

/// Noise of one kind of measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerceptSigma {
    /// Distance at which `distance_sigma_m` was measured, m.
    pub reference_distance_m: f64,
    /// σ of the distance at the reference distance, m.
    pub distance_sigma_m: f64,
    /// σ of the bearing (or of the bearing difference, for relations), rad.
    pub angle_sigma_rad: f64,
}

/// Smallest distance σ ever used, m, so that very close percepts are not over-trusted.
pub const MIN_DISTANCE_SIGMA: f64 = 0.02;

impl PerceptSigma {
    /// σ of a distance measured at `distance` m (proportional to the distance, with a floor).
    pub fn distance_sigma(&self, distance: f64) -> f64 {
        (self.distance_sigma_m * distance / self.reference_distance_m).max(MIN_DISTANCE_SIGMA)
    }

    fn check(&self, name: &str) -> Result<(), String> {
        crate::params::check_positive(
            &format!("sensor_model.{name}"),
            &[
                ("reference_distance_m", self.reference_distance_m),
                ("distance_sigma_m", self.distance_sigma_m),
                ("angle_sigma_rad", self.angle_sigma_rad),
            ],
        )
    }
}

/// Noise that grows with the square of a distance: a camera resolves an edge only to
/// about a pixel, so a distance read from an apparent size (d = r / sin(w/2)) has
/// σ_d ≈ d²·σ_w / (2r).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSigma {
    /// σ of one edge bearing (about one pixel; the ERS-7's pixel is 0.0048 rad), rad.
    /// A beacon distance the server derives from the width (a flag percept without
    /// `distance`) then has σ_d = d²·√2·edge_sigma_rad / (2r).
    pub edge_sigma_rad: f64,
    /// Growth with the square of the distance of the σ of a ball distance the client
    /// read from the ball's width (`BallPercept.distance_from_width`), 1/m (≈ √2·edge
    /// σ / (2·ball radius)). Such a distance keeps `[sensor_model.ball]`'s σ at its
    /// reference distance: its proportional part is what this part leaves of it
    /// there. A distance measured otherwise stays proportional. 0: proportional only.
    pub ball_distance_sigma_per_m2: f64,
}

/// The ERS-7's camera (208 px over 56.9°, edges blurred by 0.3 px) as `locus sim
/// calibrate` measures it: an edge to 0.0021 rad (0.42 px), a ball distance read from
/// the width growing by 0.037·d² (calibrate's fit; √2·0.0021/(2·0.042) = 0.035).
/// Applied to every ball, that growth cost the paper's Experiment B under Table-1
/// noise (whose ball distances are proportional) its dominant mode in 9 of 100 seeds,
/// against 2: hence only for percepts that say their distance came from the width.
impl Default for CameraSigma {
    fn default() -> Self {
        Self {
            edge_sigma_rad: 0.0021,
            ball_distance_sigma_per_m2: 0.037,
        }
    }
}

/// Noise of every percept and relation kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorModel {
    pub ball: PerceptSigma,
    pub flag: PerceptSigma,
    pub goal: PerceptSigma,
    /// Ball–flag relation: σ of the derived ball-to-flag distance and of the angle difference.
    pub flag_ball: PerceptSigma,
    /// Ball–goal relation.
    pub goal_ball: PerceptSigma,
    /// Distance noise that grows with the square of the distance.
    pub camera: CameraSigma,
}

const fn sigma(reference_mm: f64, distance_mm: f64, angle: f64) -> PerceptSigma {
    PerceptSigma {
        reference_distance_m: reference_mm / 1000.0,
        distance_sigma_m: distance_mm / 1000.0,
        angle_sigma_rad: angle,
    }
}

impl Default for SensorModel {
    /// Table 1 of the percept-relations paper, with the ERS-7's edge σ.
    fn default() -> Self {
        Self {
            ball: sigma(1500.0, 170.0, 0.015),
            flag: sigma(2000.0, 273.0, 0.019),
            goal: sigma(2000.0, 25.0, 0.021),
            flag_ball: sigma(500.0, 196.0, 0.008),
            goal_ball: sigma(500.0, 175.0, 0.0054),
            camera: CameraSigma::default(),
        }
    }
}

impl SensorModel {
    /// Checks every σ is a positive finite number.
    pub fn validate(&self) -> Result<(), String> {
        self.ball.check("ball")?;
        self.flag.check("flag")?;
        self.goal.check("goal")?;
        self.flag_ball.check("flag_ball")?;
        self.goal_ball.check("goal_ball")?;
        crate::params::check_positive(
            "sensor_model.camera",
            &[("edge_sigma_rad", self.camera.edge_sigma_rad)],
        )?;
        crate::params::check_non_negative(
            "sensor_model.camera",
            &[(
                "ball_distance_sigma_per_m2",
                self.camera.ball_distance_sigma_per_m2,
            )],
        )?;
        // A width-derived ball distance has `[sensor_model.ball]`'s σ at its reference
        // distance: the d² part alone must not exceed it there.
        let at_reference =
            self.camera.ball_distance_sigma_per_m2 * self.ball.reference_distance_m.powi(2);
        if at_reference > self.ball.distance_sigma_m * (1.0 + 1e-9) {
            return Err(format!(
                "sensor_model.camera.ball_distance_sigma_per_m2 gives {at_reference:.3} m at \
                 sensor_model.ball.reference_distance_m, more than its distance_sigma_m {}",
                self.ball.distance_sigma_m
            ));
        }
        Ok(())
    }

    /// The ball distance's σ at distance `d` as (proportional part, quadratic part);
    /// σ² is their sum of squares. `width_derived`: the client read the distance from
    /// the ball's width, so its σ grows with d² (`ball_distance_sigma_per_m2`) and is
    /// `[sensor_model.ball]`'s at the reference distance; otherwise it is proportional.
    pub fn ball_distance_sigma_parts(&self, d: f64, width_derived: bool) -> (f64, f64) {
        if !width_derived {
            return (
                self.ball.distance_sigma_m * d / self.ball.reference_distance_m,
                0.0,
            );
        }
        let relative = self.ball.distance_sigma_m / self.ball.reference_distance_m;
        let growth = self.camera.ball_distance_sigma_per_m2;
        let at_reference = growth * self.ball.reference_distance_m;
        let linear = (relative * relative - at_reference * at_reference)
            .max(0.0)
            .sqrt();
        (linear * d, growth * d * d)
    }

    /// σ of a ball distance `d` (with the floor `MIN_DISTANCE_SIGMA`); `width_derived`
    /// as in `ball_distance_sigma_parts`.
    pub fn ball_distance_sigma(&self, d: f64, width_derived: bool) -> f64 {
        let (p, q) = self.ball_distance_sigma_parts(d, width_derived);
        p.hypot(q).max(MIN_DISTANCE_SIGMA)
    }

    /// σ of a beacon (radius `radius`) distance `d` as (proportional part, quadratic
    /// part): a distance the client measured has Table 1's proportional σ; one derived
    /// from the beacon's width the σ that two edges of `edge_sigma_rad` give.
    pub fn flag_distance_sigma_parts(
        &self,
        d: f64,
        radius: f64,
        width_derived: bool,
    ) -> (f64, f64) {
        if width_derived {
            (
                0.0,
                d * d * std::f64::consts::SQRT_2 * self.camera.edge_sigma_rad / (2.0 * radius),
            )
        } else {
            (
                self.flag.distance_sigma_m * d / self.flag.reference_distance_m,
                0.0,
            )
        }
    }

    /// σ of one edge's bearing, rad.
    pub fn edge_sigma(&self) -> f64 {
        self.camera.edge_sigma_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_one_defaults_scale_with_distance() {
        let m = SensorModel::default();
        assert!((m.ball.distance_sigma(1.5) - 0.17).abs() < 1e-12);
        assert!((m.ball.distance_sigma(3.0) - 0.34).abs() < 1e-12);
        // A measured ball distance: proportional only.
        assert_eq!(m.ball_distance_sigma_parts(3.0, false), (0.34, 0.0));
        // One read from the width: Table 1's σ at its 1.5 m, growing with d² beyond.
        let (p1, q1) = m.ball_distance_sigma_parts(1.5, true);
        let (p2, q2) = m.ball_distance_sigma_parts(3.0, true);
        assert!((p2 / p1 - 2.0).abs() < 1e-12 && (q2 / q1 - 4.0).abs() < 1e-12);
        assert!((m.ball_distance_sigma(1.5, true) - 0.17).abs() < 1e-12);
        assert!((q1 - 0.037 * 1.5 * 1.5).abs() < 1e-12);
        assert!(m.ball_distance_sigma(4.0, true) > 1.2 * m.ball_distance_sigma(4.0, false));
        // A d² part that alone exceeds the reference σ is refused, not clamped.
        let steep = SensorModel {
            camera: CameraSigma {
                ball_distance_sigma_per_m2: 0.1,
                ..m.camera
            },
            ..m
        };
        let e = steep.validate().unwrap_err();
        assert!(e.contains("ball_distance_sigma_per_m2"), "{e}");
        assert_eq!(m.ball.distance_sigma(0.01), MIN_DISTANCE_SIGMA);
        assert_eq!(m.goal_ball.angle_sigma_rad, 0.0054);
        assert!(m.validate().is_ok());
        // A width-derived beacon distance: σ_d = d²·√2·σ_edge / (2r), four times as
        // large at twice the distance.
        let (_, q1) = m.flag_distance_sigma_parts(1.5, 0.05, true);
        let (_, q2) = m.flag_distance_sigma_parts(3.0, 0.05, true);
        assert!((q1 - 1.5f64.powi(2) * 2f64.sqrt() * m.camera.edge_sigma_rad / 0.1).abs() < 1e-12);
        assert!((q2 / q1 - 4.0).abs() < 1e-12);
        assert_eq!(m.flag_distance_sigma_parts(2.0, 0.05, false), (0.273, 0.0));
    }

    #[test]
    fn overrides_parse_and_bad_values_are_rejected() {
        let m: SensorModel = toml::from_str(
            "[ball]\nreference_distance_m = 1.0\ndistance_sigma_m = 0.1\nangle_sigma_rad = 0.02\n",
        )
        .expect("parses");
        assert_eq!(m.ball.angle_sigma_rad, 0.02);
        assert_eq!(m.flag, SensorModel::default().flag);
        let mut bad = m;
        bad.goal.angle_sigma_rad = -1.0;
        assert!(bad.validate().unwrap_err().contains("sensor_model.goal"));
    }
}
