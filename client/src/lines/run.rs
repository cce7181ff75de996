//! A border-line robot's run through the real API: render what it sees along a route,
//! extract the lines, stream the frames to one robot per update method (EKF and the
//! paper's fixed gains, on identical frames), and measure how well each is localized.

use super::drive::{Crash, DrivePlan, DriveStep, OdometryDrift, Route, drive};
use super::percepts::frame_percepts;
use super::render::RayTable;
use super::{Camera, ExtractParams, Extractor, Scene};
use crate::frames::{Pose, normalize_angle, pose_from_estimate, pose_nees, pose_with_sigma};
use crate::noise::NoiseModel;
use crate::reconnect::{Backoff, FieldRecipe, ReconnectStats, ReconnectingRobot};
use crate::{ClientError, LocusClient, RobotSpec, proto};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// What to run.
#[derive(Debug, Clone)]
pub struct BorderRun {
    pub field_id: String,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub crashes: Vec<Crash>,
    pub drift: OdometryDrift,
    /// Share of image pixels replaced by random classes.
    pub pixel_noise: f64,
    pub seed: u64,
    /// Errors at most these count as localized (recovery after a crash).
    pub recovered_m: f64,
    pub recovered_rad: f64,
    /// How to recreate the field if the server forgets it (an in-memory restart);
    /// None: the field is somebody else's.
    pub recipe: Option<FieldRecipe>,
    /// Where the robot starts and walks; None: the zigzag between the side walls from
    /// its corner, registered at the true start.
    pub path: Option<BorderPath>,
}

/// A start, a route, and the pose the robot is registered with (σ 0.05 m, 0.05 rad).
#[derive(Debug, Clone)]
pub struct BorderPath {
    pub start: Pose,
    pub route: Route,
    pub registered: Pose,
}

/// σ of the pose a border robot is registered with, m and rad.
pub const REGISTERED_SIGMA: (f64, f64) = (0.05, 0.05);

impl BorderRun {
    /// Two minutes at 10 Hz with two crashes of 30 cm and 20°, as the issue asks.
    pub fn standard(field_id: &str, seed: u64) -> Self {
        Self {
            field_id: field_id.into(),
            duration_s: 120.0,
            rate_hz: 10.0,
            crashes: vec![
                Crash {
                    at_s: 40.0,
                    dx: 0.3 * 0.6,
                    dy: 0.3 * 0.8,
                    dtheta: 20f64.to_radians(),
                },
                Crash {
                    at_s: 80.0,
                    dx: -0.3 * 0.8,
                    dy: 0.3 * 0.6,
                    dtheta: -20f64.to_radians(),
                },
            ],
            drift: OdometryDrift::default(),
            pixel_noise: 0.02,
            seed,
            recovered_m: 0.10,
            recovered_rad: 3f64.to_radians(),
            recipe: None,
            path: None,
        }
    }
}

/// One method's errors over the run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseTrack {
    /// (time s, position error m, heading error rad, pose entropy bits) per frame.
    pub errors: Vec<(f64, f64, f64, f64)>,
    /// Per frame of `errors`: the truth's NEES under the reported pose covariance.
    pub nees: Vec<Option<f64>>,
    /// Over the frames outside the recovery windows (from each crash until recovered).
    pub rmse_m: f64,
    pub heading_rmse_rad: f64,
    /// Time from each crash until the estimate is back within the recovery bounds
    /// (None: never).
    pub recovery_s: Vec<Option<f64>>,
    pub final_error_m: f64,
    pub final_entropy_bits: f64,
}

/// Both methods on the same frames.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BorderReport {
    pub ekf: PoseTrack,
    pub fixed_gain: PoseTrack,
    /// Frames with at least one border line, of all frames.
    pub frames_with_lines: usize,
    pub frames: usize,
    /// What riding out server restarts cost the two robots.
    pub reconnects: ReconnectStats,
}

/// Runs `run` on an existing walled field: registers one robot per method, streams
/// every frame to both (the streams reconnect by themselves), unregisters them.
pub async fn run_border(
    client: &mut LocusClient,
    run: &BorderRun,
) -> Result<BorderReport, ClientError> {
    let field = client.get_field(&run.field_id).await?;
    let map = field.map.unwrap_or_default();
    let carpet = map.carpet.unwrap_or_default();
    let (start, route, registered) = match &run.path {
        Some(p) => (p.start, p.route.clone(), p.registered),
        None => {
            let route = Route::zigzag(carpet.x_max, carpet.y_max);
            let start = Pose {
                x: route.waypoints[0].0 - 0.5,
                y: route.waypoints[0].1 - 0.5,
                theta: 0.5,
            };
            (start, route, start)
        }
    };
    let mut rng = StdRng::seed_from_u64(run.seed);
    let plan = DrivePlan {
        duration_s: run.duration_s,
        rate_hz: run.rate_hz,
        crashes: run.crashes.clone(),
        drift: run.drift,
        noise: NoiseModel::default(),
    };
    let steps = drive(&route, start, &plan, &mut rng);
    let methods = [
        ("border-ekf", proto::LocalizerKind::BorderKalman),
        ("border-fixed-gain", proto::LocalizerKind::BorderFixedGain),
    ];
    let mut streams = Vec::new();
    for (id, kind) in methods {
        let spec = RobotSpec {
            field_id: run.field_id.clone(),
            robot_id: id.into(),
            team: "blue".into(),
            localizer: kind,
            initial_pose: Some(pose_with_sigma(
                &registered,
                REGISTERED_SIGMA.0,
                REGISTERED_SIGMA.1,
            )),
            ignore_modeled_ball: false,
        };
        client.register_robot(&spec).await?;
        streams.push(ReconnectingRobot::new(
            client.clone(),
            spec,
            run.recipe.clone(),
            Backoff::default(),
        ));
    }
    let camera = Camera::default();
    let scene = Scene::from_map(&map);
    let params = ExtractParams::default();
    // Only the columns the extractor scans are drawn.
    let rays = RayTable::new(&camera, params.column_step);
    let extractor = Extractor::new(camera, params);
    let mut tracks = [Vec::new(), Vec::new()];
    let mut nees = [Vec::new(), Vec::new()];
    let mut entropies = [0.0; 2];
    let mut with_lines = 0;
    for (k, step) in steps.iter().enumerate() {
        let img = scene.render_with(&rays, &step.truth, run.pixel_noise, &mut rng);
        let extraction = extractor.extract(&img);
        let (lines, goal) = frame_percepts(&extraction, &map);
        with_lines += usize::from(!lines.is_empty());
        for (m, (id, _)) in methods.iter().enumerate() {
            let frame = proto::Frame {
                field_id: run.field_id.clone(),
                robot_id: (*id).into(),
                sequence: k as u64 + 1,
                capture_time_us: (step.time_s * 1e6) as u64,
                odometry: Some(step.odometry),
                border_lines: lines.clone(),
                goal_sighting: goal.clone(),
                ..Default::default()
            };
            // None: applied before a lost connection, its estimate lost with it.
            let Some(e) = streams[m].exchange(frame).await? else {
                continue;
            };
            let (est, entropy) = pose_from_estimate(&e);
            entropies[m] = entropy;
            nees[m].push(pose_nees(&e, &step.truth));
            tracks[m].push((
                step.time_s,
                (est.x - step.truth.x).hypot(est.y - step.truth.y),
                normalize_angle(est.theta - step.truth.theta).abs(),
                entropy,
            ));
        }
    }
    let mut reconnects = ReconnectStats::default();
    for s in &mut streams {
        s.finish();
        reconnects.add(&s.stats);
    }
    for (id, _) in methods {
        client.unregister_robot(&run.field_id, id).await?;
    }
    let [ekf, fixed_gain] = [0, 1].map(|m| {
        let (errors, nees) = (std::mem::take(&mut tracks[m]), std::mem::take(&mut nees[m]));
        summarize(errors, nees, entropies[m], &steps, run)
    });
    Ok(BorderReport {
        ekf,
        fixed_gain,
        frames_with_lines: with_lines,
        frames: steps.len(),
        reconnects,
    })
}

fn summarize(
    errors: Vec<(f64, f64, f64, f64)>,
    nees: Vec<Option<f64>>,
    entropy: f64,
    steps: &[DriveStep],
    run: &BorderRun,
) -> PoseTrack {
    let ok = |e: &(f64, f64, f64, f64)| e.1 <= run.recovered_m && e.2 <= run.recovered_rad;
    let mut recovery_s = Vec::new();
    let mut excluded = vec![false; errors.len()];
    for (k, step) in steps.iter().enumerate() {
        if !step.crashed {
            continue;
        }
        let back = (k..errors.len()).find(|&j| ok(&errors[j]));
        let until = back.unwrap_or(errors.len());
        excluded[k..until].iter_mut().for_each(|x| *x = true);
        recovery_s.push(back.map(|j| errors[j].0 - step.time_s));
    }
    let kept: Vec<&(f64, f64, f64, f64)> = errors
        .iter()
        .zip(&excluded)
        .filter(|(_, x)| !**x)
        .map(|(e, _)| e)
        .collect();
    let n = kept.len().max(1) as f64;
    PoseTrack {
        rmse_m: (kept.iter().map(|e| e.1 * e.1).sum::<f64>() / n).sqrt(),
        heading_rmse_rad: (kept.iter().map(|e| e.2 * e.2).sum::<f64>() / n).sqrt(),
        recovery_s,
        final_error_m: errors.last().map_or(0.0, |e| e.1),
        final_entropy_bits: entropy,
        errors,
        nees,
    }
}
