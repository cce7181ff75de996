//! `locus sim placements`: many random one-second trials of robots standing still,
//! each seeing the ball and one landmark, against the server's two ball-fusion modes
//! and a batch maximum-likelihood reference (`ml`).
//!
//! Each trial puts the ball at a random spot of the four-legged carpet and 2–4 robots
//! 0.5–4.5 m from it and from the one beacon or goal each looks at (a different one
//! per robot), turned so both are inside the camera (`View::Only`). Trial kinds cycle: two robots, none localized
//! (their loci typically cross twice); 2–4 robots of which the first is localized
//! (registered with its true pose, σ 0.05 m / 0.05 rad); 3–4 robots, none localized.
//! Every trial creates a fresh PERCEPT_RELATIONS and a BELIEF_MERGE field, sends 1 s
//! of frames at 30 Hz (the same percepts to both), reads the ball (GetWorld) and
//! deletes the fields.

use super::ml::{MlFrame, MlOptions, MlProblem, MlRobot, MlSolution};
use super::world::{View, others, percepts};
use crate::frames::{Pose, Vec2, normalize_angle, pose_with_sigma};
use crate::noise::{ImageNoise, NoiseModel};
use crate::reconnect::{Backoff, FieldRecipe, ReconnectStats, ReconnectingRobot};
use crate::{ClientError, ConnectOptions, LocusClient, RobotSpec, proto};
use indicatif::{ProgressBar, ProgressStyle};
use locus_field::observation::AiboCamera;
use locus_proto::convert;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// σ a localized robot is registered with, m and rad.
pub const LOCALIZED_SIGMA: (f64, f64) = (0.05, 0.05);
/// χ²₂ at 3σ (99.7 %): a NEES at most this counts as consistent.
pub const NEES_3_SIGMA: f64 = 11.8;
/// A ball error at most this counts as a hit, m.
pub const WITHIN_M: f64 = 0.10;
/// An ML minimum this far (m) from the best makes a trial ambiguous.
pub const AMBIGUOUS_M: f64 = 0.2;

/// What `placements` was asked for.
#[derive(Debug, Clone)]
pub struct PlacementsOptions {
    /// The server and how to reach it (TLS, token, timeout).
    pub connection: ConnectOptions,
    pub trials: usize,
    pub seed: u64,
    /// The simulator's noise, and the ML's.
    pub noise: NoiseModel,
    /// Its name and scale, for the report.
    pub noise_name: String,
    pub noise_scale: f64,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub progress: bool,
}

/// One robot of a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Placed {
    pub pose: Pose,
    /// The landmark it looks at: a beacon or a goal id.
    pub landmark: String,
    pub is_goal: bool,
    pub localized: bool,
}

impl Placed {
    /// What the robot sees in every image: its one landmark and the ball.
    pub fn view(&self) -> View {
        let only = vec![self.landmark.clone()];
        let (flags, goals) = if self.is_goal {
            (vec![], only)
        } else {
            (only, vec![])
        };
        View::Only {
            flags,
            goals,
            ball: true,
        }
    }
}

/// One trial's setting.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    pub ball: (f64, f64),
    pub robots: Vec<Placed>,
}

/// What one ball-fusion mode reported at the end of a trial.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ModeResult {
    pub available: bool,
    /// Error of the dominant (heaviest) mode, m.
    pub dominant_error_m: Option<f64>,
    /// Error of the mode nearest the truth, m.
    pub best_error_m: Option<f64>,
    /// Mode weights, heaviest first.
    pub weights: Vec<f64>,
    pub entropy_bits: Option<f64>,
    /// The truth's squared Mahalanobis distance under the dominant mode's covariance.
    pub nees: Option<f64>,
    /// dominant_error_m / the ML's error.
    pub ratio_to_ml: Option<f64>,
    /// σ along the major and the minor axis of the dominant mode's covariance, m.
    #[serde(default)]
    pub sigma_major_m: Option<f64>,
    #[serde(default)]
    pub sigma_minor_m: Option<f64>,
    /// Where the dominant mode is, m.
    #[serde(default)]
    pub dominant: Option<(f64, f64)>,
}

/// One trial.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrialRow {
    pub trial: usize,
    pub robots: usize,
    pub localized: bool,
    pub landmarks: Vec<String>,
    pub ball: (f64, f64),
    /// Error of the ML's best minimum, m (None: no minimum found).
    pub ml_error_m: Option<f64>,
    /// The ML's best minimum's ball, m.
    #[serde(default)]
    pub ml_ball: Option<(f64, f64)>,
    /// Error of the ML minimum nearest the truth, m.
    pub ml_nearest_error_m: Option<f64>,
    /// Distinct ML minima within the cost margin.
    pub ml_solutions: usize,
    /// A second ML minimum at least `AMBIGUOUS_M` from the best.
    pub ambiguous: bool,
    pub relations: ModeResult,
    pub merge: ModeResult,
}

/// The distribution over a group of trials.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GroupStats {
    pub trials: usize,
    /// Dominant-mode error: median, 90th percentile, share within 10 cm.
    pub median_m: Option<f64>,
    pub p90_m: Option<f64>,
    pub within_10cm: Option<f64>,
    /// Error of the best (nearest) mode: median and share within 10 cm.
    pub best_mode_median_m: Option<f64>,
    pub best_mode_within_10cm: Option<f64>,
    pub entropy_median_bits: Option<f64>,
    /// The ML's best minimum and its minimum nearest the truth: medians.
    pub ml_median_m: Option<f64>,
    pub ml_nearest_median_m: Option<f64>,
    pub ratio_median: Option<f64>,
    pub ratio_p90: Option<f64>,
    pub nees_mean: Option<f64>,
    #[serde(default)]
    pub nees_median: Option<f64>,
    /// Share of trials with NEES ≤ 11.8 (χ²₂ at 3σ).
    pub nees_within_3sigma: Option<f64>,
}

/// One fusion mode over all, the unique and the ambiguous trials.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    pub all: GroupStats,
    pub unique: GroupStats,
    pub ambiguous: GroupStats,
}

/// The report of `locus sim placements` (`--json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlacementsReport {
    pub scenario: String,
    pub seed: u64,
    pub noise: String,
    pub noise_scale: f64,
    pub trials: usize,
    pub frames: usize,
    pub methods: Vec<MethodSummary>,
    pub rows: Vec<TrialRow>,
    /// What riding out server restarts cost the trials' robots.
    #[serde(default)]
    pub reconnects: ReconnectStats,
}

fn carpet(map: &proto::FieldMap) -> (f64, f64, f64, f64) {
    let c = map.carpet.unwrap_or_default();
    (c.x_min, c.x_max, c.y_min, c.y_max)
}

/// Angles (field frame) of the extremes of what a robot at `p` must see of landmark
/// `id`; None if it cannot see it from there.
fn landmark_extremes(map: &proto::FieldMap, id: &str, p: Vec2) -> Option<(Vec2, Vec<f64>)> {
    if let Some(l) = map.landmarks.iter().find(|l| l.id == id) {
        let c = convert::point(l.position);
        let d = (c - p).norm();
        if d <= 2.0 * l.radius {
            return None;
        }
        let a = (c.y - p.y).atan2(c.x - p.x);
        let h = (l.radius / d).asin();
        return Some((c, vec![a + h, a - h]));
    }
    let g = map.goals.iter().find(|g| g.id == id)?;
    let (l, r) = (convert::point(g.left_post), convert::point(g.right_post));
    let c = 0.5 * (l + r);
    // In front of the goal: the left post to the left of the right one.
    let (al, ar) = ((l.y - p.y).atan2(l.x - p.x), (r.y - p.y).atan2(r.x - p.x));
    if normalize_angle(al - ar) <= 0.05 {
        return None;
    }
    Some((c, vec![al, ar]))
}

/// A pose 0.5–4.5 m from the ball and from `landmark`, turned so both are inside the
/// camera (3° margin); None if none is found.
fn place_robot(
    map: &proto::FieldMap,
    camera: &AiboCamera,
    ball: (f64, f64),
    landmark: &str,
    others: &[Placed],
    rng: &mut StdRng,
) -> Option<Pose> {
    let (x0, x1, y0, y1) = carpet(map);
    let b = Vec2::new(ball.0, ball.1);
    let margin = 3f64.to_radians();
    let half_fov = 0.5 * camera.horizontal_fov_rad - margin;
    let ball_r = if map.ball_radius > 0.0 {
        map.ball_radius
    } else {
        0.042
    };
    for _ in 0..4000 {
        let p = Vec2::new(
            rng.random_range(x0 + 0.2..x1 - 0.2),
            rng.random_range(y0 + 0.2..y1 - 0.2),
        );
        let db = (b - p).norm();
        if !(0.5..=4.5).contains(&db) {
            continue;
        }
        if others
            .iter()
            .any(|o| (Vec2::new(o.pose.x, o.pose.y) - p).norm() < 0.3)
        {
            continue;
        }
        let Some((c, extremes)) = landmark_extremes(map, landmark, p) else {
            continue;
        };
        if !(0.5..=4.5).contains(&(c - p).norm()) {
            continue;
        }
        let ab = (b.y - p.y).atan2(b.x - p.x);
        let hb = (ball_r / db).asin();
        let mut rel = vec![hb, -hb];
        rel.extend(extremes.iter().map(|a| normalize_angle(a - ab)));
        let lo = rel.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rel.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let slack = half_fov - 0.5 * (hi - lo);
        if slack <= 0.0 {
            continue;
        }
        let theta = normalize_angle(ab + 0.5 * (lo + hi) + rng.random_range(-slack..slack));
        return Some(Pose::new(p.x, p.y, theta));
    }
    None
}

/// The setting of trial `i`.
pub fn placement(
    map: &proto::FieldMap,
    camera: &AiboCamera,
    i: usize,
    rng: &mut StdRng,
) -> Placement {
    let (x0, x1, y0, y1) = carpet(map);
    let landmarks: Vec<(String, bool)> = map
        .landmarks
        .iter()
        .map(|l| (l.id.clone(), false))
        .chain(map.goals.iter().map(|g| (g.id.clone(), true)))
        .collect();
    loop {
        let ball = (
            rng.random_range(x0 + 0.1..x1 - 0.1),
            rng.random_range(y0 + 0.1..y1 - 0.1),
        );
        let (n, localized) = match i % 3 {
            0 => (2, false),
            1 => (rng.random_range(2..=4), true),
            _ => (rng.random_range(3..=4), false),
        };
        let mut robots: Vec<Placed> = Vec::new();
        for r in 0..n {
            let mut placed = None;
            for _ in 0..20 {
                let (id, is_goal) = &landmarks[rng.random_range(0..landmarks.len())];
                // Two robots on one beacon only put the ball on a circle around it.
                if robots.iter().any(|r| &r.landmark == id) {
                    continue;
                }
                if let Some(pose) = place_robot(map, camera, ball, id, &robots, rng) {
                    placed = Some(Placed {
                        pose,
                        landmark: id.clone(),
                        is_goal: *is_goal,
                        localized: localized && r == 0,
                    });
                    break;
                }
            }
            match placed {
                Some(p) => robots.push(p),
                None => break,
            }
        }
        if robots.len() == n {
            return Placement { ball, robots };
        }
    }
}

fn mode_result(ball: Option<&proto::BallEstimate>, truth: (f64, f64)) -> ModeResult {
    let Some(b) = ball.filter(|b| b.available) else {
        return ModeResult::default();
    };
    let err = |p: Option<proto::Vec2>| {
        let p = p.unwrap_or_default();
        (p.x - truth.0).hypot(p.y - truth.1)
    };
    let (pos, cov) = match b.modes.first() {
        Some(m) => (m.position, m.covariance),
        None => (b.position, b.covariance),
    };
    let dominant = err(pos);
    let best = b
        .modes
        .iter()
        .map(|m| err(m.position))
        .fold(dominant, f64::min);
    let nees = cov.and_then(|c| {
        let p = pos.unwrap_or_default();
        let (dx, dy) = (truth.0 - p.x, truth.1 - p.y);
        let det = c.xx * c.yy - c.xy * c.xy;
        (det > 0.0).then(|| (c.yy * dx * dx - 2.0 * c.xy * dx * dy + c.xx * dy * dy) / det)
    });
    // Eigenvalues of the symmetric 2×2 covariance.
    let axes = cov.map(|c| {
        let (mean, half) = (
            0.5 * (c.xx + c.yy),
            (0.25 * (c.xx - c.yy).powi(2) + c.xy * c.xy).sqrt(),
        );
        ((mean + half).max(0.0).sqrt(), (mean - half).max(0.0).sqrt())
    });
    ModeResult {
        available: true,
        dominant_error_m: Some(dominant),
        best_error_m: Some(best),
        weights: b.modes.iter().map(|m| m.weight).collect(),
        entropy_bits: Some(b.entropy_bits),
        nees,
        ratio_to_ml: None,
        sigma_major_m: axes.map(|a| a.0),
        sigma_minor_m: axes.map(|a| a.1),
        dominant: pos.map(|p| (p.x, p.y)),
    }
}

/// Sends one trial's frames to both fields (`fusions[i]` the mode of `fields[i]`) and
/// reads their balls; returns the ML inputs and what reconnecting cost as well.
async fn run_trial(
    clients: &mut [LocusClient; 2],
    fields: &[String; 2],
    fusions: [proto::BallFusionMode; 2],
    map: &proto::FieldMap,
    p: &Placement,
    o: &PlacementsOptions,
    rng: &mut StdRng,
) -> Result<(Vec<MlRobot>, [ModeResult; 2], ReconnectStats), ClientError> {
    let camera = AiboCamera::default();
    // streams[i][r]: robot r on fields[i], riding out server restarts.
    let mut streams: [Vec<ReconnectingRobot>; 2] = [Vec::new(), Vec::new()];
    for (i, (c, f)) in clients.iter_mut().zip(fields).enumerate() {
        for (r, robot) in p.robots.iter().enumerate() {
            let spec = RobotSpec {
                field_id: f.clone(),
                robot_id: format!("r{}", r + 1),
                team: "blue".into(),
                localizer: proto::LocalizerKind::Mcl,
                initial_pose: robot
                    .localized
                    .then(|| pose_with_sigma(&robot.pose, LOCALIZED_SIGMA.0, LOCALIZED_SIGMA.1)),
                ignore_modeled_ball: false,
            };
            c.register_robot(&spec).await?;
            let recipe = FieldRecipe {
                preset: locus_field::presets::FOUR_LEGGED_2005.into(),
                fusion: fusions[i],
            };
            streams[i].push(ReconnectingRobot::new(
                c.clone(),
                spec,
                Some(recipe),
                Backoff::default(),
            ));
        }
    }
    let views: Vec<View> = p.robots.iter().map(Placed::view).collect();
    let poses: Vec<Pose> = p.robots.iter().map(|r| r.pose).collect();
    let mut ml: Vec<MlRobot> = p
        .robots
        .iter()
        .map(|r| MlRobot {
            frames: Vec::new(),
            prior: r
                .localized
                .then_some((r.pose, LOCALIZED_SIGMA.0, LOCALIZED_SIGMA.1)),
        })
        .collect();
    let n = (o.duration_s * o.rate_hz).round().max(1.0) as usize;
    for k in 0..n {
        for (r, robot) in p.robots.iter().enumerate() {
            let t = (k + 1) as f64 / o.rate_hz + 0.001 * r as f64;
            let img = ImageNoise::new(o.noise, rng);
            let others = others(&poses, r);
            let (ball, flags, goals) = percepts(
                map,
                &camera,
                &views[r],
                &robot.pose,
                0.0,
                Some(p.ball),
                &others,
                &img,
                rng,
            );
            let frame = proto::Frame {
                robot_id: format!("r{}", r + 1),
                sequence: k as u64 + 1,
                capture_time_us: (t * 1e6).round() as u64,
                odometry: Some(proto::Odometry::default()),
                ball,
                flags: flags.clone(),
                goals: goals.clone(),
                ..Default::default()
            };
            ml[r].frames.push(MlFrame { ball, flags, goals });
            let (a, b) = streams.split_at_mut(1);
            let (fa, fb) = (
                proto::Frame {
                    field_id: fields[0].clone(),
                    ..frame.clone()
                },
                proto::Frame {
                    field_id: fields[1].clone(),
                    ..frame
                },
            );
            let (ra, rb) = tokio::join!(a[0][r].exchange(fa), b[0][r].exchange(fb));
            ra?;
            rb?;
        }
    }
    let mut reconnects = ReconnectStats::default();
    for s in streams.iter_mut().flatten() {
        s.finish();
        reconnects.add(&s.stats);
    }
    let mut out = [ModeResult::default(), ModeResult::default()];
    for (i, (c, f)) in clients.iter_mut().zip(fields).enumerate() {
        let w = c.get_world(f, 0).await?;
        out[i] = mode_result(w.ball.as_ref(), p.ball);
    }
    Ok((ml, out, reconnects))
}

/// The errors of the ML's best minimum and of its minimum nearest `truth`, and
/// whether another minimum lies `AMBIGUOUS_M` or more from the best.
pub(crate) fn ml_errors(s: &[MlSolution], truth: (f64, f64)) -> (Option<f64>, Option<f64>, bool) {
    let err = |x: &MlSolution| (x.ball.0 - truth.0).hypot(x.ball.1 - truth.1);
    let best = s.first().map(err);
    let nearest = s.iter().map(err).reduce(f64::min);
    let ambiguous = s.first().is_some_and(|b| {
        s.iter()
            .skip(1)
            .any(|x| (x.ball.0 - b.ball.0).hypot(x.ball.1 - b.ball.1) >= AMBIGUOUS_M)
    });
    (best, nearest, ambiguous)
}

/// Runs every trial and summarizes them.
pub async fn run_placements(
    o: &PlacementsOptions,
    map_field: &str,
) -> Result<PlacementsReport, ClientError> {
    let connect = || o.connection.connect();
    let mut clients = [connect().await?, connect().await?];
    let map = convert::map_to_proto(&locus_field::presets::four_legged_2005());
    let camera = AiboCamera::default();
    let mut rng = StdRng::seed_from_u64(o.seed ^ 0x91ace);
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
        let p = placement(&map, &camera, i, &mut rng);
        let fields = [
            format!("{map_field}-{}-{i}", o.seed),
            format!("{map_field}-{}-{i}-merge", o.seed),
        ];
        let fusions = [
            proto::BallFusionMode::PerceptRelations,
            proto::BallFusionMode::BeliefMerge,
        ];
        for (c, (f, mode)) in clients.iter_mut().zip(fields.iter().zip(fusions)) {
            // A field left over from an interrupted run with the same seed.
            let _ = c.delete_field(f).await;
            c.create_field(f, locus_field::presets::FOUR_LEGGED_2005, mode)
                .await?;
        }
        let result = run_trial(&mut clients, &fields, fusions, &map, &p, o, &mut rng).await;
        for (c, f) in clients.iter_mut().zip(&fields) {
            let _ = c.delete_field(f).await;
        }
        let (ml_robots, [mut relations, mut merge], trial_reconnects) = result?;
        reconnects.add(&trial_reconnects);
        frames += ml_robots.iter().map(|r| r.frames.len()).sum::<usize>() * 2;
        let (map2, noise) = (map.clone(), o.noise);
        let solutions = tokio::task::spawn_blocking(move || {
            MlProblem::new(&map2, &noise, &ml_robots).solve(&MlOptions::default())
        })
        .await
        .map_err(|e| ClientError::Invalid(format!("ML task: {e}")))?;
        let (ml_error_m, ml_nearest_error_m, ambiguous) = ml_errors(&solutions, p.ball);
        for m in [&mut relations, &mut merge] {
            m.ratio_to_ml = m
                .dominant_error_m
                .zip(ml_error_m)
                .map(|(f, e)| f / e.max(1e-9));
        }
        rows.push(TrialRow {
            trial: i,
            robots: p.robots.len(),
            localized: p.robots.iter().any(|r| r.localized),
            landmarks: p.robots.iter().map(|r| r.landmark.clone()).collect(),
            ball: p.ball,
            ml_error_m,
            ml_ball: solutions.first().map(|s| s.ball),
            ml_nearest_error_m,
            ml_solutions: solutions.len(),
            ambiguous,
            relations,
            merge,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let methods = vec![
        summarize("percept relations", &rows, |r| &r.relations),
        summarize("belief merge", &rows, |r| &r.merge),
    ];
    Ok(PlacementsReport {
        scenario: "placements".into(),
        seed: o.seed,
        noise: o.noise_name.clone(),
        noise_scale: o.noise_scale,
        trials: rows.len(),
        frames,
        methods,
        rows,
        reconnects,
    })
}

/// The q-quantile (nearest rank) of `v`; None if empty.
pub fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if q == 0.5 {
        let n = s.len();
        return Some(if n % 2 == 1 {
            s[n / 2]
        } else {
            0.5 * (s[n / 2 - 1] + s[n / 2])
        });
    }
    let k = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    Some(s[k - 1])
}

/// Share of `v` for which `ok` holds; None if empty.
pub(crate) fn share(v: &[f64], ok: impl Fn(f64) -> bool) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().filter(|x| ok(**x)).count() as f64 / v.len() as f64)
}

fn group(rows: &[&TrialRow], mode: impl Fn(&TrialRow) -> &ModeResult) -> GroupStats {
    let col = |f: &dyn Fn(&TrialRow) -> Option<f64>| -> Vec<f64> {
        rows.iter().filter_map(|r| f(r)).collect()
    };
    let dominant = col(&|r| mode(r).dominant_error_m);
    let best = col(&|r| mode(r).best_error_m);
    let entropy = col(&|r| mode(r).entropy_bits);
    let ml = col(&|r| r.ml_error_m);
    let ml_nearest = col(&|r| r.ml_nearest_error_m);
    let ratio = col(&|r| mode(r).ratio_to_ml);
    let nees = col(&|r| mode(r).nees);
    GroupStats {
        trials: rows.len(),
        median_m: quantile(&dominant, 0.5),
        p90_m: quantile(&dominant, 0.9),
        within_10cm: share(&dominant, |x| x <= WITHIN_M),
        best_mode_median_m: quantile(&best, 0.5),
        best_mode_within_10cm: share(&best, |x| x <= WITHIN_M),
        entropy_median_bits: quantile(&entropy, 0.5),
        ml_median_m: quantile(&ml, 0.5),
        ml_nearest_median_m: quantile(&ml_nearest, 0.5),
        ratio_median: quantile(&ratio, 0.5),
        ratio_p90: quantile(&ratio, 0.9),
        nees_mean: (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64),
        nees_median: quantile(&nees, 0.5),
        nees_within_3sigma: share(&nees, |x| x <= NEES_3_SIGMA),
    }
}

fn summarize(
    method: &str,
    rows: &[TrialRow],
    mode: impl Fn(&TrialRow) -> &ModeResult + Copy,
) -> MethodSummary {
    let all: Vec<&TrialRow> = rows.iter().collect();
    let unique: Vec<&TrialRow> = rows.iter().filter(|r| !r.ambiguous).collect();
    let ambiguous: Vec<&TrialRow> = rows.iter().filter(|r| r.ambiguous).collect();
    MethodSummary {
        method: method.into(),
        all: group(&all, mode),
        unique: group(&unique, mode),
        ambiguous: group(&ambiguous, mode),
    }
}

fn m(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{:.3}", x))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{:.0}%", 100.0 * x))
}

/// The distribution as a text table.
pub fn print_placements(r: &PlacementsReport) {
    println!(
        "placements (seed {}, {} trials, noise {} ×{}): ball error of the dominant mode",
        r.seed, r.trials, r.noise, r.noise_scale
    );
    println!(
        "{:<18} {:<10} {:>6} {:>8} {:>8} {:>7} {:>9} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "method",
        "trials",
        "n",
        "median",
        "p90",
        "≤10cm",
        "best-mode",
        "≤10cm",
        "ML med",
        "MLnear",
        "ratio",
        "ratio90",
        "NEES",
        "≤3σ"
    );
    for s in &r.methods {
        for (name, g) in [
            ("all", &s.all),
            ("unique", &s.unique),
            ("ambiguous", &s.ambiguous),
        ] {
            println!(
                "{:<18} {:<10} {:>6} {:>8} {:>8} {:>7} {:>9} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
                s.method,
                name,
                g.trials,
                m(g.median_m),
                m(g.p90_m),
                pct(g.within_10cm),
                m(g.best_mode_median_m),
                pct(g.best_mode_within_10cm),
                m(g.ml_median_m),
                m(g.ml_nearest_median_m),
                g.ratio_median.map_or("-".into(), |x| format!("{x:.1}")),
                g.ratio_p90.map_or("-".into(), |x| format!("{x:.1}")),
                g.nees_mean.map_or("-".into(), |x| format!("{x:.1}")),
                pct(g.nees_within_3sigma),
            );
        }
    }
    println!(
        "errors in m; best-mode: the mode nearest the truth; ML med / MLnear: the ML's best \
         minimum / its minimum nearest the truth; ratio: dominant-mode error / ML error; \
         NEES of the dominant mode, ≤3σ: χ²₂ ≤ 11.8"
    );
}

/// Writes `trials.csv`, one row per trial, into `dir`.
pub fn write_placements_csv(r: &PlacementsReport, dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut f = std::fs::File::create(dir.join("trials.csv"))?;
    writeln!(
        f,
        "trial,robots,localized,ambiguous,ml_solutions,ball_x,ball_y,ml_error_m,ml_nearest_error_m,\
         method,dominant_error_m,best_error_m,modes,dominant_weight,entropy_bits,nees,ratio_to_ml,\
         sigma_major_m,sigma_minor_m,landmarks"
    )?;
    let o = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.5}"));
    for t in &r.rows {
        for (name, x) in [("relations", &t.relations), ("merge", &t.merge)] {
            writeln!(
                f,
                "{},{},{},{},{},{:.4},{:.4},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                t.trial,
                t.robots,
                t.localized,
                t.ambiguous,
                t.ml_solutions,
                t.ball.0,
                t.ball.1,
                o(t.ml_error_m),
                o(t.ml_nearest_error_m),
                name,
                o(x.dominant_error_m),
                o(x.best_error_m),
                x.weights.len(),
                o(x.weights.first().copied()),
                o(x.entropy_bits),
                o(x.nees),
                o(x.ratio_to_ml),
                o(x.sigma_major_m),
                o(x.sigma_minor_m),
                t.landmarks.join(" "),
            )?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placements_see_the_ball_and_their_landmark_inside_the_camera() {
        let map = convert::map_to_proto(&locus_field::presets::four_legged_2005());
        let camera = AiboCamera::default();
        let mut rng = StdRng::seed_from_u64(3);
        for i in 0..60 {
            let p = placement(&map, &camera, i, &mut rng);
            assert!((2..=4).contains(&p.robots.len()));
            assert_eq!(p.robots.iter().filter(|r| r.localized).count(), i % 3 % 2);
            if i % 3 == 0 {
                assert_eq!(p.robots.len(), 2);
            }
            let mut ids: Vec<&str> = p.robots.iter().map(|r| r.landmark.as_str()).collect();
            ids.sort_unstable();
            ids.dedup();
            assert_eq!(ids.len(), p.robots.len());
            for r in &p.robots {
                let (bb, bd) = r.pose.observe(Vec2::new(p.ball.0, p.ball.1));
                assert!((0.5..=4.5).contains(&bd) && camera.in_view(bb, 0.0));
                let (c, ex) = landmark_extremes(&map, &r.landmark, r.pose.position()).unwrap();
                assert!((0.5..=4.5).contains(&(c - r.pose.position()).norm()));
                for a in ex {
                    assert!(camera.in_view(normalize_angle(a - r.pose.theta), 0.0));
                }
            }
        }
        assert_eq!(quantile(&[3.0, 1.0, 2.0, 4.0], 0.5), Some(2.5));
        assert_eq!(
            quantile(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0], 0.9),
            Some(9.0)
        );
    }
}
