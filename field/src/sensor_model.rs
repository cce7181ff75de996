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
}

const fn sigma(reference_mm: f64, distance_mm: f64, angle: f64) -> PerceptSigma {
    PerceptSigma {
        reference_distance_m: reference_mm / 1000.0,
        distance_sigma_m: distance_mm / 1000.0,
        angle_sigma_rad: angle,
    }
}

impl Default for SensorModel {
    /// Table 1 of the percept-relations paper.
    fn default() -> Self {
        Self {
            ball: sigma(1500.0, 170.0, 0.015),
            flag: sigma(2000.0, 273.0, 0.019),
            goal: sigma(2000.0, 25.0, 0.021),
            flag_ball: sigma(500.0, 196.0, 0.008),
            goal_ball: sigma(500.0, 175.0, 0.0054),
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
        self.goal_ball.check("goal_ball")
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
        assert_eq!(m.ball.distance_sigma(0.01), MIN_DISTANCE_SIGMA);
        assert_eq!(m.goal_ball.angle_sigma_rad, 0.0054);
        assert!(m.validate().is_ok());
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
