//! Back from the store at start: fields with their maps, robots around their last pose
//! (the covariance grown by the time the server was down), the ball around its last
//! estimate, and the configured fields the store has not seen yet.

use crate::config::{ServerConfig, StoreConfig};
use crate::error::LocusError;
use crate::estimate::{PoseEstimate, pose_sigmas};
use crate::localizer::{PoseBelief, RobotSetup};
use crate::session::registry::{MapSource, Registry};
use crate::store::snapshot::{FieldState, StoredFields};
use locus_field::geometry::Rect;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::PI;
use std::sync::Arc;
use tracing::warn;

/// The smallest σ a restart pose gets (a localizer needs a positive spread), m or rad.
const MIN_SIGMA: f64 = 1e-3;

/// Where a restored robot restarts: its last pose with its full covariance, grown by
/// the time down (a robot that walked on at a bounded speed: (rate · down)² added to
/// each of x, y and θ). Where a σ passes the carpet's diagonal (x, y) or π (θ) the
/// belief is global in it anyway: that part becomes the cap, uncorrelated.
pub(crate) fn restart_pose(
    last: &PoseEstimate,
    down_s: f64,
    store: &StoreConfig,
    carpet: Rect,
) -> PoseBelief {
    let down = down_s.max(0.0);
    let grow_xy = (store.pose_sigma_growth_m_per_s * down).powi(2);
    let grow_theta = (store.heading_sigma_growth_rad_per_s * down).powi(2);
    let mut cov = last.covariance.map(|v| if v.is_finite() { v } else { 0.0 });
    cov = 0.5 * (cov + cov.transpose());
    for (i, g) in [(0, grow_xy), (1, grow_xy), (2, grow_theta)] {
        cov[(i, i)] = cov[(i, i)].max(0.0) + g + MIN_SIGMA * MIN_SIGMA;
    }
    let diagonal = carpet.width().hypot(carpet.height());
    let (sxy, st) = pose_sigmas(&cov);
    if sxy > diagonal {
        let keep = cov[(2, 2)];
        cov = Matrix3::from_diagonal(&Vector3::new(
            diagonal * diagonal,
            diagonal * diagonal,
            keep,
        ));
    }
    if st > PI {
        let xy = cov.fixed_view::<2, 2>(0, 0).into_owned();
        cov = Matrix3::zeros();
        cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&xy);
        cov[(2, 2)] = PI * PI;
    }
    if nalgebra::Cholesky::new(cov).is_none() {
        // Correlations that the snapshot rounded into an indefinite matrix: keep the
        // variances.
        cov = Matrix3::from_diagonal(&cov.diagonal());
    }
    PoseBelief {
        pose: last.pose,
        covariance: cov,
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

    fn carpet() -> Rect {
        Rect {
            x_min: -3.0,
            x_max: 3.0,
            y_min: -2.0,
            y_max: 2.0,
        }
    }

    fn last(covariance: Matrix3<f64>) -> PoseEstimate {
        PoseEstimate {
            pose: Pose2::new(1.0, -0.5, 0.3),
            covariance,
            entropy_bits: 0.0,
            quality: Quality::Good,
        }
    }

    #[test]
    fn the_covariance_grows_with_the_time_down_and_is_capped() {
        let before = Matrix3::from_diagonal(&Vector3::new(
            0.03f64.powi(2),
            0.02f64.powi(2),
            0.05f64.powi(2),
        ));
        let store = StoreConfig::default();
        let tiny = MIN_SIGMA * MIN_SIGMA;
        let p0 = restart_pose(&last(before), 0.0, &store, carpet());
        assert_eq!(p0.pose, Pose2::new(1.0, -0.5, 0.3));
        assert!(
            (p0.covariance - before - Matrix3::identity() * tiny)
                .abs()
                .max()
                < 1e-15,
            "{p0:?}"
        );
        let p = restart_pose(&last(before), 4.0, &store, carpet());
        let g = (store.pose_sigma_growth_m_per_s * 4.0).powi(2);
        let gt = (store.heading_sigma_growth_rad_per_s * 4.0).powi(2);
        assert!((p.covariance[(0, 0)] - (0.03f64.powi(2) + g + tiny)).abs() < 1e-12);
        assert!((p.covariance[(1, 1)] - (0.02f64.powi(2) + g + tiny)).abs() < 1e-12);
        assert!((p.covariance[(2, 2)] - (0.05f64.powi(2) + gt + tiny)).abs() < 1e-12);
        let far = restart_pose(&last(before), 1e6, &store, carpet());
        // The carpet's diagonal is √52 m.
        assert!((far.covariance[(0, 0)] - 52.0).abs() < 1e-9);
        assert!((far.covariance[(2, 2)] - PI * PI).abs() < 1e-12);
    }

    #[test]
    fn correlations_of_the_last_belief_are_kept() {
        // σx 0.2, σy 0.05, correlation 0.8 between x and y, 0.5 between y and θ.
        let mut before = Matrix3::from_diagonal(&Vector3::new(0.04, 0.0025, 0.01));
        before[(0, 1)] = 0.8 * 0.2 * 0.05;
        before[(1, 0)] = before[(0, 1)];
        before[(1, 2)] = 0.5 * 0.05 * 0.1;
        before[(2, 1)] = before[(1, 2)];
        let p = restart_pose(&last(before), 0.0, &StoreConfig::default(), carpet());
        for (i, j) in [(0, 1), (1, 0), (1, 2), (2, 1), (0, 2)] {
            assert!(
                (p.covariance[(i, j)] - before[(i, j)]).abs() < 1e-15,
                "({i}, {j})"
            );
        }
        assert!(p.cholesky_factor().is_some());
    }
}
