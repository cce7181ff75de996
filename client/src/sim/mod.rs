//! The simulated multi-robot client (`locus sim`): a real gRPC client that drives the
//! server as a team of robots would and measures how well it localizes them.

pub mod ball_tracking;
pub mod calibrate;
pub mod engine;
pub mod ml;
pub mod placements;
pub mod plot;
pub mod poses;
pub mod report;
pub mod scenarios;
pub mod world;

use crate::frames::pose_with_sigma;
use crate::lines::run::{BorderReport, BorderRun, PoseTrack, run_border};
use crate::noise::NoiseKind;
use crate::reconnect::FieldRecipe;
use crate::{ClientError, ConnectOptions, LocusClient, RobotSpec, cleanup, proto};
use engine::{EngineOptions, run_engine};
use locus_field::observation::AiboCamera;
use ml::{MlOptions, MlProblem, MlRobot};
use report::{
    BallReport, MethodReport, MethodSeries, MlReference, Report, RobotReport, method_report,
};
use scenarios::{Plan, PlanOptions, Scenario, plan};
use std::time::Duration;

/// Everything `locus sim` was asked for.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// The server and how to reach it (TLS, token, timeout): every connection of the
    /// run, the robots' reconnects included, is made with it.
    pub connection: ConnectOptions,
    pub field_id: String,
    pub scenario: Scenario,
    pub robots: Option<usize>,
    pub duration_s: Option<f64>,
    pub rate_hz: Option<f64>,
    pub realtime: bool,
    pub drop_probability: f64,
    pub delay_probability: f64,
    pub seed: u64,
    pub progress: bool,
    /// The simulator's percept noise, and a factor on all its σ (1: as measured).
    pub noise: NoiseKind,
    pub noise_scale: f64,
    /// Trials of the placements (default `DEFAULT_TRIALS`) and poses
    /// (`DEFAULT_POSE_TRIALS`) scenarios.
    pub trials: Option<usize>,
    /// The tag in the run's field ids; None: one unique to the run. The server seeds
    /// its filters from the field ids, so a run repeats exactly only with the same tag
    /// (and seed), one run at a time.
    pub run_tag: Option<String>,
    /// In a scenario whose robots and ball stand still, also solve the batch ML of the
    /// ball from the frames sent (`Report::ml_reference`; ~0.5 s per run).
    pub ml_reference: bool,
}

impl SimOptions {
    /// `scenario` against `server` with the `locus sim` defaults: the `default` field,
    /// the scenario's own duration and rate, lockstep, no drops or delays, seed 1,
    /// camera noise, no progress bar, a 5 s connection timeout, plaintext or TLS
    /// with the webpki roots by the URL, the token from `LOCUS_TOKEN`.
    pub fn new(server: impl Into<String>, scenario: Scenario) -> Self {
        Self {
            connection: ConnectOptions::new(&server.into(), Duration::from_secs(5)),
            field_id: "default".into(),
            scenario,
            robots: None,
            duration_s: None,
            rate_hz: None,
            realtime: false,
            drop_probability: 0.0,
            delay_probability: 0.0,
            seed: 1,
            progress: false,
            noise: NoiseKind::default(),
            noise_scale: 1.0,
            trials: None,
            run_tag: None,
            ml_reference: true,
        }
    }
}

/// σ (m, rad) of the initial pose a scenario's robot is registered with.
pub(crate) const INITIAL_POSE_SIGMA: (f64, f64) = (0.1, 0.1);

/// Trials of `placements` unless --trials says otherwise.
pub const DEFAULT_TRIALS: usize = 200;
/// Trials of `poses` unless --trials says otherwise (a third of them each kind).
pub const DEFAULT_POSE_TRIALS: usize = 90;

/// Runs a scenario against the server and returns its report. The fields the
/// scenario creates carry a tag unique to the run (two runs of one scenario never
/// collide) and are deleted afterwards, also when the run fails or is interrupted
/// (Ctrl-C, SIGTERM: an error after the cleanup).
pub async fn run(o: &SimOptions) -> Result<Report, ClientError> {
    let tag = o.run_tag.clone().unwrap_or_else(cleanup::run_tag);
    let mut admin = o.connection.connect().await?;
    let result = tokio::select! {
        r = run_tagged(o, &tag) => r,
        () = cleanup::interrupted() => Err(ClientError::Invalid(
            "interrupted; the run's fields were deleted".into(),
        )),
    };
    // Every field with the run's tag, also what an interrupted run left half done
    // (an empty tag, the fixed names of one run at a time, has nothing to sweep).
    let swept = if tag.is_empty() {
        Vec::new()
    } else {
        admin.list_fields().await.unwrap_or_default()
    };
    for f in swept {
        if f.field_id.starts_with("sim-") && f.field_id.contains(&format!("-{tag}")) {
            let _ = admin.delete_field(&f.field_id).await;
        }
    }
    // `free` joins an existing field: its robots are what the run leaves there.
    if o.scenario == Scenario::Free
        && !tag.is_empty()
        && let Ok(world) = admin.get_world(&o.field_id, 0).await
    {
        let prefix = scenarios::free_robot_prefix(&tag);
        for r in world
            .robots
            .iter()
            .filter(|r| r.robot_id.starts_with(&prefix))
        {
            let _ = admin.unregister_robot(&o.field_id, &r.robot_id).await;
        }
    }
    result
}

async fn run_tagged(o: &SimOptions, tag: &str) -> Result<Report, ClientError> {
    let (default_duration, default_rate) = o.scenario.defaults();
    let duration_s = o.duration_s.unwrap_or(default_duration);
    let rate_hz = o.rate_hz.unwrap_or(default_rate);
    let mut client = o.connection.connect().await?;
    if o.scenario == Scenario::Border {
        return run_border_scenario(&mut client, o, tag, duration_s, rate_hz).await;
    }
    if o.scenario == Scenario::Placements {
        let popts = placements::PlacementsOptions {
            connection: o.connection.clone(),
            trials: o.trials.unwrap_or(DEFAULT_TRIALS),
            seed: o.seed,
            noise: o.noise.model(o.noise_scale),
            noise_name: o.noise.name().into(),
            noise_scale: o.noise_scale,
            duration_s,
            rate_hz,
            progress: o.progress,
        };
        let p = placements::run_placements(&popts, &format!("sim-placements-{tag}")).await?;
        return Ok(Report {
            scenario: p.scenario.clone(),
            seed: o.seed,
            duration_s,
            frames: p.frames,
            reconnects: p.reconnects,
            placements: Some(p),
            ..Report::default()
        });
    }
    if o.scenario == Scenario::Poses {
        let popts = poses::PosesOptions {
            connection: o.connection.clone(),
            trials: o.trials.unwrap_or(DEFAULT_POSE_TRIALS),
            seed: o.seed,
            noise: o.noise.model(o.noise_scale),
            noise_name: o.noise.name().into(),
            noise_scale: o.noise_scale,
            duration_s,
            rate_hz,
            progress: o.progress,
        };
        let p = poses::run_poses(&popts, &format!("sim-poses-{tag}")).await?;
        return Ok(Report {
            scenario: p.scenario.clone(),
            seed: o.seed,
            duration_s,
            frames: p.frames,
            reconnects: p.reconnects,
            poses: Some(p),
            ..Report::default()
        });
    }
    let area = if o.scenario == Scenario::Free {
        let f = client.get_field(&o.field_id).await?;
        let r = f
            .map
            .and_then(|m| m.field_lines.or(m.carpet))
            .unwrap_or_default();
        (r.x_min, r.x_max, r.y_min, r.y_max)
    } else {
        // The named scenarios play on the four-legged field's lines.
        let r = locus_field::presets::four_legged_2005().field_lines;
        (r.x_min, r.x_max, r.y_min, r.y_max)
    };
    let popts = PlanOptions {
        field_id: o.field_id.clone(),
        robots: o.robots,
        duration_s,
        rate_hz,
        seed: o.seed,
        run_tag: tag.to_string(),
    };
    let Some(plan) = plan(o.scenario, &popts, area) else {
        return Err(ClientError::Invalid("scenario has no plan".into()));
    };
    for m in plan.methods.iter().filter(|m| !m.existing) {
        // A field left over from an interrupted run with the same seed.
        let _ = client.delete_field(&m.target.field_id).await;
        client
            .create_field(&m.target.field_id, &m.preset, m.fusion)
            .await?;
    }
    let result = run_plan(&mut client, o, &plan, duration_s).await;
    for m in &plan.methods {
        if m.existing {
            for id in &m.target.robot_ids {
                let _ = client.unregister_robot(&m.target.field_id, id).await;
            }
        } else {
            let _ = client.delete_field(&m.target.field_id).await;
        }
    }
    result
}

async fn run_plan(
    client: &mut LocusClient,
    o: &SimOptions,
    plan: &Plan,
    duration_s: f64,
) -> Result<Report, ClientError> {
    let mut specs = Vec::new();
    for m in &plan.methods {
        let mut per = Vec::new();
        for (r, reg) in m.registrations.iter().enumerate() {
            let spec = RobotSpec {
                field_id: m.target.field_id.clone(),
                robot_id: m.target.robot_ids[r].clone(),
                team: "blue".into(),
                localizer: reg.localizer,
                initial_pose: reg
                    .initial_pose
                    .map(|p| pose_with_sigma(&p, INITIAL_POSE_SIGMA.0, INITIAL_POSE_SIGMA.1)),
                ignore_modeled_ball: reg.ignore_modeled_ball,
            };
            client.register_robot(&spec).await?;
            per.push(spec);
        }
        specs.push(per);
    }
    let field = client.get_field(&plan.methods[0].target.field_id).await?;
    let map = field.map.unwrap_or_default();
    let targets: Vec<_> = plan.methods.iter().map(|m| m.target.clone()).collect();
    let eopts = EngineOptions {
        connection: o.connection.clone(),
        realtime: o.realtime,
        drop_probability: o.drop_probability,
        delay_probability: o.delay_probability,
        noise: o.noise.model(o.noise_scale),
        camera: AiboCamera::default(),
        progress: o.progress,
        seed: o.seed,
    };
    let run = run_engine(&map, &plan.robots, &plan.ball, &targets, &specs, &eopts).await?;
    let (samples, reconnects) = (run.samples, run.reconnects);
    let mut reports = Vec::new();
    let mut series = Vec::new();
    for (i, m) in plan.methods.iter().enumerate() {
        let expected: Vec<bool> = m
            .registrations
            .iter()
            .map(|r| r.expected_to_converge)
            .collect();
        let (r, s) = method_report(
            &samples,
            i,
            &m.name,
            &plan.robot_ids,
            &expected,
            plan.disturbed_at,
        );
        reports.push(r);
        series.push(s);
    }
    let ml_reference = if o.ml_reference && plan.is_still() {
        let robots: Vec<MlRobot> = run
            .percepts
            .into_iter()
            .zip(&plan.methods[0].registrations)
            .map(|(frames, registration)| MlRobot {
                frames,
                prior: registration
                    .initial_pose
                    .map(|p| (p, INITIAL_POSE_SIGMA.0, INITIAL_POSE_SIGMA.1)),
            })
            .collect();
        let (noise, map2) = (eopts.noise, map.clone());
        let solutions = tokio::task::spawn_blocking(move || {
            MlProblem::new(&map2, &noise, &robots).solve(&MlOptions::default())
        })
        .await
        .map_err(|e| ClientError::Invalid(format!("ML task: {e}")))?;
        let truth = plan.ball.at(0.0).0;
        let (best, nearest, _) = placements::ml_errors(&solutions, truth);
        best.zip(nearest).map(|(error_m, nearest_error_m)| {
            let ratio = |r: Option<&MethodReport>| {
                r.and_then(|m| m.ball.final_error_m)
                    .map(|e| e / error_m.max(1e-9))
            };
            MlReference {
                error_m,
                nearest_error_m,
                minima: solutions.len(),
                ratio: ratio(reports.first()),
                baseline_ratio: ratio(reports.get(1)),
            }
        })
    } else {
        None
    };
    let mut reports = reports.into_iter();
    Ok(Report {
        scenario: o.scenario.name().into(),
        seed: o.seed,
        duration_s,
        frames: samples.len(),
        main: reports.next().unwrap_or_default(),
        baseline: reports.next(),
        series,
        ball_tracking: ball_tracking::ball_tracking(&samples, 0, &plan.ball.kick_times()),
        events: plan.events(),
        placements: None,
        poses: None,
        reconnects,
        ml_reference,
    })
}

fn track_report(id: &str, t: &PoseTrack) -> RobotReport {
    RobotReport {
        id: id.into(),
        pose_rmse_m: t.rmse_m,
        heading_rmse_rad: t.heading_rmse_rad,
        final_error_m: t.final_error_m,
        convergence_s: t.recovery_s.last().copied().flatten(),
        // The border localizers keep a Gaussian; the server's histogram entropy of it
        // is clamped to 0 below one cell, so a 0 means "not available" here.
        final_entropy_bits: (t.final_entropy_bits > 0.0).then_some(t.final_entropy_bits),
        expected_to_converge: true,
    }
}

fn track_series(method: &str, id: &str, t: &PoseTrack) -> MethodSeries {
    MethodSeries {
        method: method.into(),
        ball: Vec::new(),
        robots: vec![(
            id.into(),
            t.errors.iter().map(|e| (e.0, e.1, e.2, e.3)).collect(),
        )],
    }
}

/// The border scenario: the walled field, one robot per update method on identical
/// rendered frames (see `lines::run`).
async fn run_border_scenario(
    client: &mut LocusClient,
    o: &SimOptions,
    tag: &str,
    duration_s: f64,
    rate_hz: f64,
) -> Result<Report, ClientError> {
    let field_id = format!("sim-border-{}-{tag}", o.seed);
    let _ = client.delete_field(&field_id).await;
    client
        .create_field(
            &field_id,
            locus_field::presets::MIDDLE_SIZE_2001,
            proto::BallFusionMode::PerceptRelations,
        )
        .await?;
    let mut run = BorderRun::standard(&field_id, o.seed);
    run.recipe = Some(FieldRecipe {
        preset: locus_field::presets::MIDDLE_SIZE_2001.into(),
        fusion: proto::BallFusionMode::PerceptRelations,
    });
    run.duration_s = duration_s;
    run.rate_hz = rate_hz;
    let result = run_border(client, &run).await;
    let _ = client.delete_field(&field_id).await;
    let r: BorderReport = result?;
    let method = |name: &str, t: &PoseTrack| MethodReport {
        method: name.into(),
        ball: BallReport::default(),
        robots: vec![track_report("border-robot", t)],
    };
    Ok(Report {
        scenario: "border".into(),
        seed: o.seed,
        duration_s,
        frames: r.frames,
        main: method("ekf", &r.ekf),
        baseline: Some(method("fixed gain", &r.fixed_gain)),
        series: vec![
            track_series("ekf", "border-robot", &r.ekf),
            track_series("fixed gain", "border-robot", &r.fixed_gain),
        ],
        events: run
            .crashes
            .iter()
            .map(|c| (c.at_s, "crash".to_string()))
            .collect(),
        placements: None,
        poses: None,
        reconnects: r.reconnects,
        ball_tracking: None,
        ml_reference: None,
    })
}
