//! `locus`: the command-line client of the Locus server.

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use locus_client::LocusClient;
use locus_client::load::{LoadConfig, run_load};
use std::path::PathBuf;
use std::time::Duration;

/// How a new field fuses the ball (the server config's `ball_fusion` spellings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BallFusion {
    /// Sensor fusion of ball–landmark relations from every robot (the paper's method).
    PerceptRelations,
    /// The paper's baseline: the robots' field-frame ball beliefs merged.
    BeliefMerge,
}

mod commands;

/// Command-line client of the Locus localization server.
#[derive(Debug, Parser)]
#[command(name = "locus", version)]
struct Cli {
    /// Server URL.
    #[arg(long, global = true, default_value = "http://127.0.0.1:50051")]
    server: String,

    /// Seconds to wait for the connection.
    #[arg(long, global = true, default_value_t = 5.0)]
    connect_timeout: f64,

    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the server's fields.
    Fields,
    /// Show one field's map: beacons, goals, walls.
    Field {
        /// Field id.
        #[arg(default_value = "default")]
        field_id: String,
    },
    /// Create a field from a preset (four-legged-2005, middle-size-2001).
    CreateField {
        field_id: String,
        #[arg(long, default_value = "four-legged-2005")]
        preset: String,
        /// Ball fusion, spelled as in the server config: percept-relations or
        /// belief-merge (the proto's PERCEPT_RELATIONS and BELIEF_MERGE).
        #[arg(long, value_enum, default_value_t = BallFusion::PerceptRelations)]
        ball_fusion: BallFusion,
    },
    /// Delete a field and its robots.
    DeleteField { field_id: String },
    /// Draw what the border-line camera sees from a pose on a walled field (PNG or PPM
    /// by the extension of --out).
    Render {
        /// A field with walls.
        #[arg(long, default_value = "walled")]
        field: String,
        /// Robot pose: x, y (m), θ (rad), field frame.
        #[arg(long, allow_hyphen_values = true)]
        x: f64,
        #[arg(long, allow_hyphen_values = true)]
        y: f64,
        #[arg(long, allow_hyphen_values = true, default_value_t = 0.0)]
        theta: f64,
        /// Share of pixels replaced by random classes.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Camera model (TOML with height_m, tilt_rad, focal_px, k1, width, height);
        /// default: 0.6 m high, 31° down, 260 px, k1 = −0.12, 320 × 240.
        #[arg(long)]
        camera: Option<PathBuf>,
        #[arg(long, default_value = "view.png")]
        out: PathBuf,
    },
    /// Extract the border lines of a colour-classified picture (PNG or PPM, drawn in
    /// the class colours `locus render` uses): segments in the robot frame and the
    /// bearing of a visible goal.
    Lines {
        image: PathBuf,
        #[arg(long)]
        camera: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Simulated robots driving the server: scenarios, accuracy report, plots; or
    /// `sim calibrate` to measure the sensor model.
    Sim(commands::sim::SimArgs),
    /// Show the robots and the ball of one field.
    World {
        /// Field id.
        #[arg(default_value = "default")]
        field_id: String,
    },
    /// Load generator: many streaming robots against a server on this machine
    /// (loopback only). Creates its own fields and deletes them afterwards.
    Load {
        /// Fields to create.
        #[arg(long, default_value_t = 100)]
        fields: usize,
        /// Robots per field, each with its own frame stream.
        #[arg(long, default_value_t = 5)]
        robots_per_field: usize,
        /// Frames per second per robot.
        #[arg(long, default_value_t = 20.0)]
        rate: f64,
        /// Seconds to run.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// HTTP/2 connections to spread the streams over.
        #[arg(long, default_value_t = 8)]
        connections: usize,
        /// Prefix of the field ids it creates.
        #[arg(long, default_value = "load-")]
        field_prefix: String,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// A non-negative number of seconds from the command line, as a Duration.
fn seconds(flag: &str, value: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(value)
        .map_err(|_| anyhow::anyhow!("{flag}: {value} is not a number of seconds >= 0"))
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let timeout = seconds("--connect-timeout", cli.connect_timeout)?;
    match cli.command {
        Command::Fields => {
            let mut client = LocusClient::connect(&cli.server, timeout).await?;
            for f in client.list_fields().await? {
                let map = f.map.unwrap_or_default();
                println!(
                    "{:<24} preset={:<18} robots={:<4} landmarks={} goals={} walls={}",
                    f.field_id,
                    if map.preset.is_empty() {
                        "custom"
                    } else {
                        &map.preset
                    },
                    f.robot_count,
                    map.landmarks.len(),
                    map.goals.len(),
                    map.walls.len()
                );
            }
        }
        Command::Field { field_id } => {
            let mut client = LocusClient::connect(&cli.server, timeout).await?;
            let f = client.get_field(&field_id).await?;
            let map = f.map.context("server sent no map")?;
            println!("field {} ({})", f.field_id, map.preset);
            for l in &map.landmarks {
                let p = l.position.unwrap_or_default();
                println!(
                    "  beacon {:<22} at ({:+.2}, {:+.2}) r={}",
                    l.id, p.x, p.y, l.radius
                );
            }
            for g in &map.goals {
                let (a, b) = (
                    g.left_post.unwrap_or_default(),
                    g.right_post.unwrap_or_default(),
                );
                println!(
                    "  goal   {:<22} posts ({:+.2}, {:+.2}) ({:+.2}, {:+.2})",
                    g.id, a.x, a.y, b.x, b.y
                );
            }
            println!("  walls  {}", map.walls.len());
        }
        Command::CreateField {
            field_id,
            preset,
            ball_fusion,
        } => {
            let mut client = LocusClient::connect(&cli.server, timeout).await?;
            let mode = match ball_fusion {
                BallFusion::PerceptRelations => {
                    locus_client::proto::BallFusionMode::PerceptRelations
                }
                BallFusion::BeliefMerge => locus_client::proto::BallFusionMode::BeliefMerge,
            };
            client.create_field(&field_id, &preset, mode).await?;
            println!("created field {field_id} ({preset})");
        }
        Command::DeleteField { field_id } => {
            let mut client = LocusClient::connect(&cli.server, timeout).await?;
            client.delete_field(&field_id).await?;
            println!("deleted field {field_id}");
        }
        Command::Render {
            field,
            x,
            y,
            theta,
            noise,
            seed,
            camera,
            out,
        } => {
            let cam = commands::lines::camera(camera.as_deref())?;
            let mut client = LocusClient::connect(&cli.server, timeout).await?;
            let pose = locus_client::frames::Pose { x, y, theta };
            commands::lines::render(&mut client, &field, pose, noise, seed, cam, &out).await?;
        }
        Command::Lines {
            image,
            camera,
            json,
        } => {
            let cam = commands::lines::camera(camera.as_deref())?;
            commands::lines::lines(&image, cam, json)?;
        }
        Command::Sim(args) => commands::sim::sim(&cli.server, args).await?,
        Command::World { field_id } => {
            let mut client = LocusClient::connect(&cli.server, timeout).await?;
            let w = client.get_world(&field_id, 0).await?;
            for r in &w.robots {
                let pose = r.pose.as_ref().and_then(|p| p.pose).unwrap_or_default();
                println!(
                    "robot {:<16} team={:<8} frames={:<6} pose=({:+.3}, {:+.3}, {:+.3})",
                    r.robot_id, r.team, r.frames, pose.x, pose.y, pose.theta
                );
            }
            if let Some(b) = &w.ball {
                let p = b.position.unwrap_or_default();
                println!(
                    "ball available={} at ({:+.3}, {:+.3}) entropy={:.2} bits",
                    b.available, p.x, p.y, b.entropy_bits
                );
            }
        }
        Command::Load {
            fields,
            robots_per_field,
            rate,
            duration,
            connections,
            field_prefix,
            json,
        } => {
            let cfg = LoadConfig {
                server: cli.server.clone(),
                fields,
                robots_per_field,
                rate_hz: rate,
                duration: seconds("--duration", duration)?,
                connections,
                field_prefix,
            };
            let r = run_load(&cfg).await?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{} robots, {} frames in {:.1} s: {:.0} frames/s, {} errors",
                    r.robots, r.frames, r.elapsed_s, r.frames_per_s, r.errors
                );
                println!(
                    "latency p50 {} µs, p90 {} µs, p99 {} µs, max {} µs",
                    r.latency_p50_us, r.latency_p90_us, r.latency_p99_us, r.latency_max_us
                );
            }
        }
    }
    Ok(())
}
