//! `locus sim`: run a scenario and report, or calibrate the sensor model.

use super::{ServerArgs, UsageError};
use anyhow::Context;
use clap::{Args, Subcommand};
use locus_client::noise::NoiseKind;
use locus_client::sim::calibrate::{calibrate, to_toml};
use locus_client::sim::plot::write_plots;
use locus_client::sim::report::{print_table, write_csv};
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use std::path::PathBuf;

/// Simulated robots against the server: a scenario, a report, plots.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SimArgs {
    #[command(subcommand)]
    pub action: Option<SimAction>,
    /// What to simulate. Each named scenario creates the fields it needs (with their
    /// preset and ball-fusion mode) and deletes them afterwards; `free` runs robots on
    /// the existing field given by --field.
    #[arg(value_enum, default_value = "free")]
    pub scenario: Scenario,
    /// Field for the free scenario (must exist on the server).
    #[arg(long, value_name = "FIELD_ID", default_value = "default")]
    pub field: String,
    /// Robots for the free and match scenarios, 1 to 64 (default 4 and 5).
    #[arg(long, value_name = "N")]
    pub robots: Option<usize>,
    /// Simulated seconds, up to 3600 (default per scenario: experiments 2–3 s,
    /// match/free 20 s, kidnap 10 s, border 120 s, placements 1 s, poses 3 s).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Frames per second per robot, 0.5 to 200 (default 30; border 10).
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Pace frames to the wall clock instead of sending them as fast as the server
    /// answers (lockstep).
    #[arg(long)]
    pub realtime: bool,
    /// Probability (0 to 1) that a frame is dropped (its odometry goes with the next
    /// one).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub drop: f64,
    /// Probability (0 to 1) that a frame is delayed until the robot's next capture
    /// time.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub delay: f64,
    /// Seed of every random choice: the same seed gives the same run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Percept noise of the simulated cameras: `camera` (the default; edges quantized
    /// to the ERS-7's 208 px with 0.3 px blur, flag distance only from the edge width,
    /// so errors grow with distance as a real camera's do) or `table1` (the paper's
    /// Table 1 σ, correlated within an image, as its experiments had them).
    #[arg(long, value_enum, default_value_t = NoiseKind::default())]
    pub noise: NoiseKind,
    /// Factor on every σ of the noise (camera: on the pixel size), e.g. 0.01 to check
    /// the placements harness's ML reference.
    #[arg(long, default_value_t = 1.0)]
    pub noise_scale: f64,
    /// Trials of the placements (default 200) and poses (default 90) scenarios.
    #[arg(long, value_name = "N")]
    pub trials: Option<usize>,
    /// Tag in the ids of the fields the run creates (default: one unique to the run,
    /// so concurrent runs never collide). The server seeds its filters from the field
    /// ids: give the same tag (and --seed) to repeat a run exactly.
    #[arg(long, value_name = "TAG")]
    pub run_tag: Option<String>,
    /// Print the report as one JSON object (documented in the README).
    #[arg(long)]
    pub json: bool,
    /// Write the time series as CSV files (ball.csv, robots.csv) into this directory.
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Write PNG and SVG plots of error and entropy over time into this directory.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    #[command(flatten)]
    pub server: ServerArgs,
}

#[derive(Debug, Subcommand)]
pub enum SimAction {
    /// Measure the σ of single percepts and of percept relations from simulated
    /// frames (as the paper's Table 1) and write them as a server config file.
    /// Offline: needs no server.
    Calibrate {
        /// Simulated images to measure, at least 100.
        #[arg(long, value_name = "N", default_value_t = 50_000)]
        frames: usize,
        /// Seed of the simulated percept noise (the same seed gives the same σ).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output file (load it with `locus-server --config FILE`).
        #[arg(long, value_name = "FILE", default_value = "sensor-model.toml")]
        out: PathBuf,
        /// Print the measured σ as one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Percept noise to measure: `camera` (the default; edges quantized to the
        /// ERS-7's pixels: the fitted edge σ and the d² growth of the ball distance's σ
        /// are what the server needs in `[sensor_model.camera]`) or `table1`.
        #[arg(long, value_enum, default_value_t = NoiseKind::default())]
        noise: NoiseKind,
    },
}

fn usage(ok: bool, msg: &str) -> Result<(), UsageError> {
    if ok {
        Ok(())
    } else {
        Err(UsageError(msg.into()))
    }
}

pub async fn sim(a: SimArgs) -> anyhow::Result<()> {
    if let Some(SimAction::Calibrate {
        frames,
        seed,
        out,
        json,
        noise,
    }) = a.action
    {
        usage(frames >= 100, "--frames must be at least 100")?;
        let c = calibrate(noise.model(1.0), frames, seed);
        std::fs::write(&out, to_toml(&c, frames, seed))
            .with_context(|| format!("writing {}", out.display()))?;
        if json {
            let entries: serde_json::Map<String, serde_json::Value> = c
                .entries()
                .into_iter()
                .map(|(name, s)| {
                    (
                        name.to_string(),
                        serde_json::json!({
                            "distance_sigma_m": s.sigma.distance_sigma_m,
                            "reference_distance_m": s.sigma.reference_distance_m,
                            "angle_sigma_rad": s.sigma.angle_sigma_rad,
                            "samples": s.samples,
                        }),
                    )
                })
                .collect();
            println!(
                "{}",
                serde_json::json!({"frames": frames, "seed": seed, "noise": noise.name(), "out": out,
                    "sensor_model": entries,
                    "camera": {"edge_sigma_rad": c.camera.edge_sigma_rad,
                               "ball_distance_sigma_per_m2": c.camera.ball_distance_sigma_per_m2}})
            );
            return Ok(());
        }
        let rows: Vec<Vec<String>> = c
            .entries()
            .into_iter()
            .map(|(name, s)| {
                vec![
                    name.to_string(),
                    format!("{:.4}", s.sigma.distance_sigma_m),
                    format!("{:.2}", s.sigma.reference_distance_m),
                    format!("{:.4}", s.sigma.angle_sigma_rad),
                    s.samples.to_string(),
                ]
            })
            .collect();
        use super::table::Align::{Left, Right};
        super::table::print(
            &[
                "PERCEPT",
                "DISTANCE σ (m)",
                "AT (m)",
                "ANGLE σ (rad)",
                "SAMPLES",
            ],
            &[Left, Right, Right, Right, Right],
            &rows,
        );
        println!(
            "camera: edge σ {:.5} rad (from beacon widths), ball distance σ grows by {:.4}·d² m",
            c.camera.edge_sigma_rad, c.camera.ball_distance_sigma_per_m2
        );
        println!("wrote {}", out.display());
        return Ok(());
    }
    for (flag, p) in [("--drop", a.drop), ("--delay", a.delay)] {
        usage(
            (0.0..=1.0).contains(&p),
            &format!("{flag} must be in [0, 1]"),
        )?;
    }
    if let Some(d) = a.duration {
        usage(
            d.is_finite() && d > 0.0 && d <= 3600.0,
            "--duration must be in (0, 3600] s",
        )?;
    }
    if let Some(r) = a.rate {
        usage(
            r.is_finite() && (0.5..=200.0).contains(&r),
            "--rate must be in [0.5, 200] Hz",
        )?;
    }
    usage(
        a.noise_scale.is_finite() && a.noise_scale > 0.0 && a.noise_scale <= 100.0,
        "--noise-scale must be in (0, 100]",
    )?;
    if let Some(n) = a.trials {
        usage((1..=100_000).contains(&n), "--trials must be in 1..=100000")?;
    }
    if let Some(n) = a.robots {
        usage((1..=64).contains(&n), "--robots must be in 1..=64")?;
    }
    let opts = SimOptions {
        connection: a.server.options()?,
        field_id: a.field,
        scenario: a.scenario,
        robots: a.robots,
        duration_s: a.duration,
        rate_hz: a.rate,
        realtime: a.realtime,
        drop_probability: a.drop,
        delay_probability: a.delay,
        seed: a.seed,
        progress: !a.json,
        noise: a.noise,
        noise_scale: a.noise_scale,
        trials: a.trials,
        run_tag: a.run_tag,
        ml_reference: true,
    };
    let report = run(&opts).await?;
    if let (true, Some(p)) = (a.json, &report.placements) {
        println!("{}", serde_json::to_string_pretty(p)?);
    } else if let (true, Some(p)) = (a.json, &report.poses) {
        println!("{}", serde_json::to_string_pretty(p)?);
    } else if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    if let Some(dir) = &a.csv {
        write_csv(&report, dir).with_context(|| format!("writing CSV into {}", dir.display()))?;
    }
    if let Some(dir) = &a.plot {
        write_plots(&report, dir)
            .map_err(|e| anyhow::anyhow!("plotting into {}: {e}", dir.display()))?;
    }
    Ok(())
}
