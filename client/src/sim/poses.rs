//! `locus sim poses`: many random self-localization trials, each one robot at a random
//! pose walking a random route (turning towards each waypoint) for a few seconds, and
//! how far its pose is from the truth after 1 s and at the end, with the truth's NEES
//! under the pose covariance the server reported.
//!
//! Trial kinds cycle: MCL on the four-legged field without an initial pose (global
//! localization from the beacons and goals the scanning head sees); MCL registered
//! with a pose drawn around the truth (σ 0.1 m, 0.1 rad; tracking); and the border-line
//! robot on the walled field (registered with a pose drawn around the truth, σ 0.05 m,
//! 0.05 rad), whose rendered images go to the EKF and to the paper's fixed gains. Each
//! trial creates a fresh field and deletes it afterwards.

use super::INITIAL_POSE_SIGMA;
use super::engine::{EngineOptions, Target, run_engine};
use super::placements::{quantile, share};
use super::scenarios::{random_route, walking};
use super::world::{HeadScan, SimBall, SimRobot, View};
use crate::frames::{Pose, normalize_angle, pose_with_sigma};
use crate::lines::drive::{BORDER_GAIT, Route};
use crate::lines::run::{BorderPath, BorderRun, PoseTrack, REGISTERED_SIGMA, run_border};
use crate::noise::NoiseModel;
use crate::reconnect::ReconnectStats;
use crate::{ClientError, ConnectOptions, LocusClient, RobotSpec, proto};
use indicatif::{ProgressBar, ProgressStyle};
use locus_field::observation::AiboCamera;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// χ²₃ at 3σ (99.73 %): a pose NEES at most this counts as consistent.
pub const POSE_NEES_3_SIGMA: f64 = 14.16;
/// The first snapshot of every trial, s after its start.
pub const EARLY_S: f64 = 1.0;

/// What `poses` was asked for.
#[derive(Debug, Clone)]
pub struct PosesOptions {
    pub connection: ConnectOptions,
    pub trials: usize,
    pub seed: u64,
    /// The MCL robots' percept noise (the border robot's comes from its images), and
    /// its name and scale for the report.
    pub noise: NoiseModel,
    pub noise_name: String,
    pub noise_scale: f64,
    pub duration_s: f64,
    /// MCL frame rate (the border robot runs at the border scenario's).
    pub rate_hz: f64,
    pub progress: bool,
}

/// The localizers the trials compare.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseMethod {
    /// MCL registered without a pose.
    MclGlobal,
    /// MCL registered with a pose around the truth.
    MclTracking,
    BorderEkf,
    BorderFixedGain,
}

impl PoseMethod {
    pub const ALL: [PoseMethod; 4] = [
        PoseMethod::MclGlobal,
        PoseMethod::MclTracking,
        PoseMethod::BorderEkf,
        PoseMethod::BorderFixedGain,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PoseMethod::MclGlobal => "mcl, no initial pose",
            PoseMethod::MclTracking => "mcl, initial pose",
            PoseMethod::BorderEkf => "border ekf",
            PoseMethod::BorderFixedGain => "border fixed gain",
        }
    }
}

/// A trial's pose error at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseAt {
    /// Seconds since the trial started, of the last answer at or before the snapshot.
    pub time_s: f64,
    pub error_m: f64,
    pub heading_error_deg: f64,
    /// The truth's NEES under the reported covariance (None: none reported).
    pub nees: Option<f64>,
}

/// One localizer in one trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseTrial {
    pub trial: usize,
    pub method: PoseMethod,
    /// The true start pose (x m, y m, θ rad).
    pub start: (f64, f64, f64),
    /// At `EARLY_S` and at the end; None where no answer had come yet.
    pub at: Vec<Option<PoseAt>>,
}

/// The distribution of one localizer's trials at one instant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseStats {
    pub time_s: f64,
    pub trials: usize,
    pub median_m: Option<f64>,
    pub p90_m: Option<f64>,
    pub within_5cm: Option<f64>,
    pub heading_median_deg: Option<f64>,
    pub heading_p90_deg: Option<f64>,
    pub within_2deg: Option<f64>,
    pub nees_median: Option<f64>,
    pub nees_mean: Option<f64>,
    /// Share of trials with NEES ≤ `POSE_NEES_3_SIGMA` (a trial without a covariance
    /// counts as outside).
    pub nees_within_3sigma: Option<f64>,
}

/// One localizer's distribution at each snapshot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseGroup {
    pub method: PoseMethod,
    pub name: String,
    pub at: Vec<PoseStats>,
}

/// Every trial and the distributions, as `--json` prints them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PosesReport {
    pub scenario: String,
    pub seed: u64,
    pub noise: String,
    pub noise_scale: f64,
    pub trials: usize,
    pub duration_s: f64,
    pub frames: usize,
    pub groups: Vec<PoseGroup>,
    pub rows: Vec<PoseTrial>,
    pub reconnects: ReconnectStats,
}

/// A uniform pose inside `area` (x_min, x_max, y_min, y_max), any heading.
fn random_pose(area: (f64, f64, f64, f64), rng: &mut StdRng) -> Pose {
    Pose::new(
        rng.random_range(area.0..area.1),
        rng.random_range(area.2..area.3),
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    )
}

/// `truth` moved by a draw of σ (`sigma_xy` per axis, `sigma_theta`): the pose a
/// localizer is told, so the σ it is told is honest.
fn perturbed(truth: &Pose, (sigma_xy, sigma_theta): (f64, f64), rng: &mut StdRng) -> Pose {
    let g = |rng: &mut StdRng, s: f64| Normal::new(0.0, s).map_or(0.0, |n| n.sample(rng));
    Pose::new(
        truth.x + g(rng, sigma_xy),
        truth.y + g(rng, sigma_xy),
        normalize_angle(truth.theta + g(rng, sigma_theta)),
    )
}

/// Capture times within this of a snapshot count as at it, s.
const TIME_TOLERANCE_S: f64 = 1e-6;

/// The snapshot instants of a trial of `duration_s`.
fn snapshot_times(duration_s: f64) -> Vec<f64> {
    if duration_s > EARLY_S + TIME_TOLERANCE_S {
        vec![EARLY_S, duration_s]
    } else {
        vec![duration_s]
    }
}

/// At each of `times`, the last of `series` (time s, error m, heading error rad,
/// NEES) at or before it (None before the first answer).
fn snapshots(series: &[(f64, f64, f64, Option<f64>)], times: &[f64]) -> Vec<Option<PoseAt>> {
    times
        .iter()
        .map(|&t| {
            series
                .iter()
                .rev()
                .find(|s| s.0 <= t + TIME_TOLERANCE_S)
                .map(|s| PoseAt {
                    time_s: s.0,
                    error_m: s.1,
                    heading_error_deg: s.2.to_degrees(),
                    nees: s.3,
                })
        })
        .collect()
}

/// One MCL trial on a fresh four-legged field: the robot, its route and the ball drawn
/// from `rng`, registered as `method` says.
async fn mcl_trial(
    client: &mut LocusClient,
    field_id: &str,
    method: PoseMethod,
    o: &PosesOptions,
    rng: &mut StdRng,
) -> Result<(Pose, Vec<Option<PoseAt>>, usize, ReconnectStats), ClientError> {
    let map = locus_field::presets::four_legged_2005();
    let lines = map.field_lines;
    let inner = (
        lines.x_min + 0.4,
        lines.x_max - 0.4,
        lines.y_min + 0.4,
        lines.y_max - 0.4,
    );
    let start = random_pose(inner, rng);
    let route = random_route(inner, rng);
    let c = map.carpet;
    let ball = (
        rng.random_range(c.x_min + 0.2..c.x_max - 0.2),
        rng.random_range(c.y_min + 0.2..c.y_max - 0.2),
    );
    let initial =
        (method == PoseMethod::MclTracking).then(|| perturbed(&start, INITIAL_POSE_SIGMA, rng));
    let robot = SimRobot {
        id: "r1".into(),
        steps: walking(&route, start, (o.duration_s, o.rate_hz), Vec::new(), rng),
        rate_hz: o.rate_hz,
        offset_s: 0.0,
        view: View::Camera,
        head: HeadScan {
            amplitude_rad: 50f64.to_radians(),
            period_s: 2.0,
        },
        initial_pose: initial,
    };
    let spec = RobotSpec {
        field_id: field_id.into(),
        robot_id: "r1".into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: initial
            .map(|p| pose_with_sigma(&p, INITIAL_POSE_SIGMA.0, INITIAL_POSE_SIGMA.1)),
        ignore_modeled_ball: false,
    };
    let _ = client.delete_field(field_id).await;
    client
        .create_field(
            field_id,
            locus_field::presets::FOUR_LEGGED_2005,
            proto::BallFusionMode::PerceptRelations,
        )
        .await?;
    let result = async {
        client.register_robot(&spec).await?;
        let field = client.get_field(field_id).await?;
        let pmap = field.map.unwrap_or_default();
        let eopts = EngineOptions {
            connection: o.connection.clone(),
            realtime: false,
            drop_probability: 0.0,
            delay_probability: 0.0,
            noise: o.noise,
            camera: AiboCamera::default(),
            progress: false,
            seed: rng.random(),
        };
        let target = Target {
            field_id: field_id.into(),
            robot_ids: vec!["r1".into()],
        };
        run_engine(
            &pmap,
            std::slice::from_ref(&robot),
            &SimBall::still(ball),
            &[target],
            &[vec![spec.clone()]],
            &eopts,
        )
        .await
    }
    .await;
    let _ = client.delete_field(field_id).await;
    let run = result?;
    let series: Vec<_> = run
        .samples
        .iter()
        .map(|s| (s.time_s, s.pose_error_m, s.heading_error_rad, s.pose_nees))
        .collect();
    let sent = run.percepts.iter().map(Vec::len).sum();
    Ok((
        start,
        snapshots(&series, &snapshot_times(o.duration_s)),
        sent,
        run.reconnects,
    ))
}

/// One border-line trial on a fresh walled field: both border localizers on the same
/// rendered frames.
async fn border_trial(
    client: &mut LocusClient,
    field_id: &str,
    o: &PosesOptions,
    rng: &mut StdRng,
) -> Result<(Pose, [Vec<Option<PoseAt>>; 2], usize, ReconnectStats), ClientError> {
    let map = locus_field::presets::middle_size_2001();
    let c = map.carpet;
    let inner = (c.x_min + 1.0, c.x_max - 1.0, c.y_min + 1.0, c.y_max - 1.0);
    let start = random_pose(inner, rng);
    let mut route: Route = random_route(inner, rng);
    (route.speed_mps, route.turn_rate) = BORDER_GAIT;
    let registered = perturbed(&start, REGISTERED_SIGMA, rng);
    let preset = locus_field::presets::MIDDLE_SIZE_2001;
    let _ = client.delete_field(field_id).await;
    client
        .create_field(field_id, preset, proto::BallFusionMode::PerceptRelations)
        .await?;
    let mut run = BorderRun::standard(field_id, rng.random());
    run.crashes.clear();
    run.duration_s = o.duration_s;
    run.path = Some(BorderPath {
        start,
        route,
        registered,
    });
    let result = run_border(client, &run).await;
    let _ = client.delete_field(field_id).await;
    let r = result?;
    let times = snapshot_times(o.duration_s);
    let at = |t: &PoseTrack| {
        let series: Vec<_> = t
            .errors
            .iter()
            .zip(&t.nees)
            .map(|(e, n)| (e.0, e.1, e.2, *n))
            .collect();
        snapshots(&series, &times)
    };
    // Frames sent: the same images to both localizers.
    Ok((
        start,
        [at(&r.ekf), at(&r.fixed_gain)],
        2 * r.frames,
        r.reconnects,
    ))
}

/// Runs every trial (kinds cycling: MCL global, MCL tracking, border) and summarizes.
pub async fn run_poses(o: &PosesOptions, field_prefix: &str) -> Result<PosesReport, ClientError> {
    let mut client = o.connection.connect().await?;
    let mut rng = StdRng::seed_from_u64(o.seed ^ 0x9053);
    let bar = if o.progress {
        let b = ProgressBar::new(o.trials as u64);
        b.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} trials {elapsed_precise} ETA {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let mut rows = Vec::new();
    let mut frames = 0;
    let mut reconnects = ReconnectStats::default();
    for i in 0..o.trials {
        let field_id = format!("{field_prefix}-{}-{i}", o.seed);
        let row = |method, start: Pose, at| PoseTrial {
            trial: i,
            method,
            start: (start.x, start.y, start.theta),
            at,
        };
        match i % 3 {
            2 => {
                let (start, [ekf, fixed], n, rc) =
                    border_trial(&mut client, &field_id, o, &mut rng).await?;
                rows.push(row(PoseMethod::BorderEkf, start, ekf));
                rows.push(row(PoseMethod::BorderFixedGain, start, fixed));
                frames += n;
                reconnects.add(&rc);
            }
            k => {
                let method = if k == 0 {
                    PoseMethod::MclGlobal
                } else {
                    PoseMethod::MclTracking
                };
                let (start, at, n, rc) =
                    mcl_trial(&mut client, &field_id, method, o, &mut rng).await?;
                rows.push(row(method, start, at));
                frames += n;
                reconnects.add(&rc);
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let times = snapshot_times(o.duration_s);
    let groups = PoseMethod::ALL
        .iter()
        .map(|&method| PoseGroup {
            method,
            name: method.name().into(),
            at: (0..times.len())
                .map(|k| {
                    let at: Vec<&PoseAt> = rows
                        .iter()
                        .filter(|r| r.method == method)
                        .filter_map(|r| r.at.get(k).and_then(Option::as_ref))
                        .collect();
                    pose_stats(times[k], &at)
                })
                .collect(),
        })
        .collect();
    Ok(PosesReport {
        scenario: "poses".into(),
        seed: o.seed,
        noise: o.noise_name.clone(),
        noise_scale: o.noise_scale,
        trials: o.trials,
        duration_s: o.duration_s,
        frames,
        groups,
        rows,
        reconnects,
    })
}

fn pose_stats(time_s: f64, at: &[&PoseAt]) -> PoseStats {
    let errors: Vec<f64> = at.iter().map(|a| a.error_m).collect();
    let headings: Vec<f64> = at.iter().map(|a| a.heading_error_deg).collect();
    let nees: Vec<f64> = at.iter().filter_map(|a| a.nees).collect();
    // Without a covariance a trial is not consistent.
    let consistent: Vec<f64> = at.iter().map(|a| a.nees.unwrap_or(f64::INFINITY)).collect();
    PoseStats {
        time_s,
        trials: at.len(),
        median_m: quantile(&errors, 0.5),
        p90_m: quantile(&errors, 0.9),
        within_5cm: share(&errors, |e| e <= 0.05),
        heading_median_deg: quantile(&headings, 0.5),
        heading_p90_deg: quantile(&headings, 0.9),
        within_2deg: share(&headings, |e| e <= 2.0),
        nees_median: quantile(&nees, 0.5),
        nees_mean: (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64),
        nees_within_3sigma: share(&consistent, |n| n <= POSE_NEES_3_SIGMA),
    }
}

fn m(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.3}"))
}

fn one(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.1}"))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{:.0}%", 100.0 * x))
}

/// The distribution as a text table.
pub fn print_poses(r: &PosesReport) {
    println!(
        "poses (seed {}, {} trials of {:.1} s, noise {} ×{}): pose error of random walking robots",
        r.seed, r.trials, r.duration_s, r.noise, r.noise_scale
    );
    println!(
        "{:<20} {:>5} {:>6} {:>8} {:>8} {:>6} {:>8} {:>8} {:>6} {:>8} {:>8} {:>6}",
        "method",
        "t (s)",
        "n",
        "median",
        "p90",
        "≤5cm",
        "head°",
        "p90°",
        "≤2°",
        "NEES med",
        "mean",
        "≤3σ"
    );
    for g in &r.groups {
        for s in &g.at {
            println!(
                "{:<20} {:>5.1} {:>6} {:>8} {:>8} {:>6} {:>8} {:>8} {:>6} {:>8} {:>8} {:>6}",
                g.name,
                s.time_s,
                s.trials,
                m(s.median_m),
                m(s.p90_m),
                pct(s.within_5cm),
                one(s.heading_median_deg),
                one(s.heading_p90_deg),
                pct(s.within_2deg),
                one(s.nees_median),
                one(s.nees_mean),
                pct(s.nees_within_3sigma),
            );
        }
    }
    println!(
        "errors in m and degrees; NEES of the reported pose covariance (x, y, θ), ≤3σ: χ²₃ ≤ {POSE_NEES_3_SIGMA}"
    );
}

/// Writes `poses.csv`, one row per trial, localizer and snapshot, into `dir`.
pub fn write_poses_csv(r: &PosesReport, dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut f = std::fs::File::create(dir.join("poses.csv"))?;
    writeln!(
        f,
        "trial,method,start_x,start_y,start_theta,time_s,error_m,heading_error_deg,nees"
    )?;
    for t in &r.rows {
        for a in t.at.iter().flatten() {
            writeln!(
                f,
                "{},{},{:.4},{:.4},{:.4},{:.4},{:.5},{:.4},{}",
                t.trial,
                t.method.name(),
                t.start.0,
                t.start.1,
                t.start.2,
                a.time_s,
                a.error_m,
                a.heading_error_deg,
                a.nees.map_or(String::new(), |n| format!("{n:.4}"))
            )?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_take_the_last_answer_at_or_before_each_instant() {
        let series = [
            (0.5, 1.0, 0.1, None),
            (1.0, 0.5, 0.05, Some(2.0)),
            (1.5, 0.2, 0.01, Some(1.0)),
            (3.0, 0.1, 0.0, Some(4.0)),
        ];
        let at: Vec<PoseAt> = snapshots(&series, &snapshot_times(3.0))
            .into_iter()
            .flatten()
            .collect();
        assert_eq!(at.len(), 2);
        assert_eq!(
            (at[0].time_s, at[0].error_m, at[0].nees),
            (1.0, 0.5, Some(2.0))
        );
        assert_eq!(
            (at[1].time_s, at[1].error_m, at[1].nees),
            (3.0, 0.1, Some(4.0))
        );
        // Before the first answer there is nothing to report, and the later snapshot
        // keeps its place.
        let late_start = snapshots(&series[1..], &[0.7, 3.0]);
        assert_eq!(late_start[0], None);
        assert_eq!(late_start[1].map(|a| a.time_s), Some(3.0));
        assert_eq!(snapshot_times(0.5), vec![0.5]);
    }

    #[test]
    fn a_trial_without_a_covariance_is_not_consistent() {
        let a = PoseAt {
            time_s: 1.0,
            error_m: 0.01,
            heading_error_deg: 0.5,
            nees: Some(1.0),
        };
        let b = PoseAt { nees: None, ..a };
        let s = pose_stats(1.0, &[&a, &b]);
        assert_eq!(s.nees_within_3sigma, Some(0.5));
        assert_eq!(s.nees_mean, Some(1.0));
        assert_eq!(s.within_5cm, Some(1.0));
    }
}
