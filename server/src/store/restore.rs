//! Back from the store at start: fields with their maps, robots around their last pose
//! (the covariance grown by the time the server was down), the ball around its last
//! estimate, and the configured fields the store has not seen yet.

use crate::config::{ServerConfig, StoreConfig};
use crate::error::LocusError;
use crate::estimate::{PoseEstimate, pose_sigmas};
use crate::localizer::{PoseWithSigma, RobotSetup};
use crate::session::registry::{MapSource, Registry};
use crate::store::snapshot::{FieldState, StoredFields};
use locus_field::geometry::Rect;
use std::f64::consts::PI;
use std::sync::Arc;
use tracing::warn;

/// The smallest σ a restart pose gets (a localizer needs a positive spread), m or rad.
const MIN_SIGMA: f64 = 1e-3;

/// Where a restored robot restarts: its last pose, its σ grown linearly with the time
/// down (a robot that walked on at a bounded speed): √(σ² + (rate · down)²), capped at
/// the carpet's diagonal and π, beyond which the belief is global anyway.
pub(crate) fn restart_pose(
    last: &PoseEstimate,
    down_s: f64,
    store: &StoreConfig,
    carpet: Rect,
) -> PoseWithSigma {
    let (sxy, st) = pose_sigmas(&last.covariance);
    let grow = |s: f64, rate: f64, cap: f64| {
        let g = rate * down_s.max(0.0);
        (s * s + g * g).sqrt().clamp(MIN_SIGMA, cap)
    };
    let diagonal = carpet.width().hypot(carpet.height());
    PoseWithSigma {
        pose: last.pose,
        sigma_xy: grow(sxy, store.pose_sigma_growth_m_per_s, diagonal),
        sigma_theta: grow(st, store.heading_sigma_growth_rad_per_s, PI),
    }
}

/// How much came back, for the start log and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Restored {
    pub fields: usize,
    pub robots: usize,
    pub balls: usize,
    pub config_fields_created: usize,
}

/// A registry with the stored fields, then the configured fields not seen before.
/// Returns the ids of `[[fields]]` the store now has seen.
pub(crate) fn restore_registry(
    config: Arc<ServerConfig>,
    stored: &StoredFields,
    now_us: u64,
) -> Result<(Registry, Restored, Vec<String>), LocusError> {
    let registry = Registry::new(config.clone());
    let mut restored = Restored::default();
    for (id, record, state) in &stored.fields {
        let handle =
            registry.create_field(id, MapSource::Map(record.map.clone()), record.fusion)?;
        restored.fields += 1;
        let Some(state) = state else { continue };
        let down_s = now_us.saturating_sub(state.taken_at_us) as f64 * 1e-6;
        let carpet = handle.map.carpet;
        handle.with_session(|session| {
            restore_state(
                session,
                state,
                down_s,
                &config.store,
                carpet,
                &mut restored,
                id,
            );
            Ok(())
        })?;
    }
    let mut seen = stored.meta.config_fields_seen.clone();
    for f in &config.fields {
        if seen.contains(&f.id) {
            continue;
        }
        seen.push(f.id.clone());
        let map = f
            .resolve_map()
            .map_err(|reason| LocusError::invalid("fields", reason))?;
        match registry.create_field(&f.id, MapSource::Map(map), f.ball_fusion) {
            Ok(_) => restored.config_fields_created += 1,
            // Created through the API under the same id: the store's field stays.
            Err(LocusError::AlreadyExists(_)) => {}
            Err(e) => return Err(e),
        }
    }
    Ok((registry, restored, seen))
}

fn restore_state(
    session: &mut crate::session::FieldSession,
    state: &FieldState,
    down_s: f64,
    store: &StoreConfig,
    carpet: Rect,
    restored: &mut Restored,
    field_id: &str,
) {
    for r in &state.robots {
        let initial = r
            .localized
            .then(|| restart_pose(&r.estimate(), down_s, store, carpet));
        let setup = RobotSetup {
            kind: r.localizer.into(),
            initial,
            ignore_modeled_ball: r.ignore_modeled_ball,
        };
        let result = session
            .restore_robot(&r.robot_id, &r.team, setup, r.history())
            .or_else(|e| {
                // A pose the map no longer accepts: the robot restarts globally.
                warn!(field_id, robot_id = %r.robot_id, error = %e, "restoring the robot without its pose");
                session.restore_robot(
                    &r.robot_id,
                    &r.team,
                    RobotSetup { initial: None, ..setup },
                    r.history(),
                )
            });
        match result {
            Ok(()) => restored.robots += 1,
            Err(e) => warn!(field_id, robot_id = %r.robot_id, error = %e, "robot not restored"),
        }
    }
    if let Some(ball) = &state.ball {
        session.restore_ball(ball.estimate());
        restored.balls += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::Quality;
    use locus_field::geometry::Pose2;
    use nalgebra::Matrix3;

    #[test]
    fn sigma_grows_with_the_time_down_and_is_capped() {
        let last = PoseEstimate {
            pose: Pose2::new(1.0, -0.5, 0.3),
            covariance: Matrix3::from_diagonal(&nalgebra::Vector3::new(
                0.03 * 0.03,
                0.02 * 0.02,
                0.05 * 0.05,
            )),
            entropy_bits: 0.0,
            quality: Quality::Good,
        };
        let store = StoreConfig::default();
        let carpet = Rect {
            x_min: -3.0,
            x_max: 3.0,
            y_min: -2.0,
            y_max: 2.0,
        };
        let p0 = restart_pose(&last, 0.0, &store, carpet);
        assert_eq!(p0.pose, last.pose);
        assert!((p0.sigma_xy - 0.03).abs() < 1e-12, "{p0:?}");
        assert!((p0.sigma_theta - 0.05).abs() < 1e-12);
        let p = restart_pose(&last, 4.0, &store, carpet);
        let g = store.pose_sigma_growth_m_per_s * 4.0;
        assert!((p.sigma_xy - (0.03f64.powi(2) + g * g).sqrt()).abs() < 1e-12);
        let far = restart_pose(&last, 1e6, &store, carpet);
        assert!((far.sigma_xy - 52f64.sqrt()).abs() < 1e-9);
        assert!((far.sigma_theta - PI).abs() < 1e-12);
    }
}
