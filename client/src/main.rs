//! `locus`: the command-line client of the Locus server.

use clap::builder::PossibleValuesParser;
use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use locus_client::fuzz::{FuzzConfig, run_fuzz};
use locus_client::load::{LoadConfig, RobotClocks, run_load};
use std::path::PathBuf;
use std::process::ExitCode;

/// How a new field fuses the ball (the server config's `ball_fusion` spellings; the
/// proto's names are accepted too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BallFusion {
    /// Sensor fusion of ball–landmark relations from every robot (the paper's method).
    #[value(
        alias = "PERCEPT_RELATIONS",
        alias = "BALL_FUSION_MODE_PERCEPT_RELATIONS"
    )]
    PerceptRelations,
    /// The paper's baseline: the robots' field-frame ball beliefs merged.
    #[value(alias = "BELIEF_MERGE", alias = "BALL_FUSION_MODE_BELIEF_MERGE")]
    BeliefMerge,
}

/// `locus load --clocks`: how the robots' frame clocks stand against each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ClockArg {
    /// Each robot at its own random phase within the period (seeded by --seed).
    Independent,
    /// Every robot in the same instant of every period.
    Aligned,
}

mod commands;

use commands::{ServerArgs, UsageError, seconds};

const EXIT_CODES: &str = "\
Exit status:
  0  success
  1  any other failure (a file that cannot be read or written, ...)
  2  usage error: an unknown flag, a bad value, a server URL that cannot be used
  3  the server refused the request (a gRPC status: NOT_FOUND, ALREADY_EXISTS, ...)
  4  no connection to the server (nothing listening, timeout, UNAVAILABLE)";

/// Command-line client of the Locus localization server.
///
/// Commands that talk to a server take --server URL (default http://127.0.0.1:50051;
/// HOST:PORT without a scheme means http://; https:// is TLS, verified with --ca FILE
/// or the webpki roots), --token TOKEN (or LOCUS_TOKEN) and --connect-timeout SECONDS.
#[derive(Debug, Parser)]
#[command(name = "locus", version, after_help = EXIT_CODES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the server's fields: id, preset, ball fusion, robots, landmarks, goals,
    /// walls.
    Fields {
        #[command(flatten)]
        server: ServerArgs,
        /// Print a JSON array, one object per field, instead of the table.
        #[arg(long)]
        json: bool,
        /// List the fields of every server of a sharded deployment instead of one
        /// (--server is then ignored): comma-separated URLs; a host that resolves to
        /// several addresses (a Kubernetes headless Service) stands for each of them.
        /// Adds a SERVER column; a server that does not answer or a field found on two
        /// servers fails the command.
        #[arg(long, value_name = "URL,...", value_delimiter = ',', num_args = 1..)]
        cluster: Vec<String>,
    },
    /// Show one field's map: beacons, goal posts and wall ends (m, field frame).
    Field {
        /// Field id.
        #[arg(default_value = "default", value_name = "FIELD_ID")]
        field_id: String,
        #[command(flatten)]
        server: ServerArgs,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Create a field from a preset.
    CreateField {
        /// Id of the new field (must not exist yet: ALREADY_EXISTS).
        #[arg(value_name = "FIELD_ID")]
        field_id: String,
        /// Map preset.
        #[arg(
            long,
            default_value = locus_field::presets::FOUR_LEGGED_2005,
            value_parser = PossibleValuesParser::new(locus_field::presets::PRESET_NAMES)
        )]
        preset: String,
        /// Ball fusion, spelled as in the server config (the proto's
        /// PERCEPT_RELATIONS / BALL_FUSION_MODE_PERCEPT_RELATIONS and BELIEF_MERGE /
        /// BALL_FUSION_MODE_BELIEF_MERGE are accepted too).
        #[arg(long, value_enum, default_value_t = BallFusion::PerceptRelations)]
        ball_fusion: BallFusion,
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Delete a field and its robots.
    DeleteField {
        /// Id of the field to delete.
        #[arg(value_name = "FIELD_ID")]
        field_id: String,
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Draw what the border-line camera sees from a pose on a walled field of the
    /// server (PNG or PPM by the extension of --out).
    Render {
        /// A field with walls (e.g. one created with --preset middle-size-2001).
        #[arg(long, value_name = "FIELD_ID", default_value = "walled")]
        field: String,
        /// Robot position x, m (field frame, +x toward the sky-blue goal).
        #[arg(long, allow_hyphen_values = true, value_name = "M")]
        x: f64,
        /// Robot position y, m (field frame).
        #[arg(long, allow_hyphen_values = true, value_name = "M")]
        y: f64,
        /// Robot heading θ, rad (counter-clockwise from +x).
        #[arg(
            long,
            allow_hyphen_values = true,
            value_name = "RAD",
            default_value_t = 0.0
        )]
        theta: f64,
        /// Share of pixels replaced by random classes, 0 to 1.
        #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
        noise: f64,
        /// Seed of the pixel noise (the same seed draws the same picture).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Camera model (TOML with height_m, tilt_rad, focal_px, k1, width, height);
        /// default: 0.6 m high, 31° down, 260 px, k1 = −0.12, 320 × 240.
        #[arg(long, value_name = "FILE")]
        camera: Option<PathBuf>,
        /// Output picture: .png or .ppm.
        #[arg(long, value_name = "FILE", default_value = "view.png")]
        out: PathBuf,
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Extract the border lines of a colour-classified picture (PNG or PPM, drawn in
    /// the class colours `locus render` uses): segments in the robot frame and the
    /// bearing of a visible goal. Offline: needs no server.
    Lines {
        /// The picture, .png or .ppm.
        #[arg(value_name = "IMAGE")]
        image: PathBuf,
        /// Camera model (TOML with height_m, tilt_rad, focal_px, k1, width, height);
        /// default: 0.6 m high, 31° down, 260 px, k1 = −0.12, 320 × 240.
        #[arg(long, value_name = "FILE")]
        camera: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Simulated robots driving the server: scenarios, accuracy report, plots; or
    /// `sim calibrate` (offline) to measure the sensor model.
    Sim(commands::sim::SimArgs),
    /// Show the robots and the ball of one field; --watch follows them.
    World {
        /// Field id.
        #[arg(default_value = "default", value_name = "FIELD_ID")]
        field_id: String,
        /// Follow the world (WatchWorld) until Ctrl-C or --count snapshots.
        #[arg(long)]
        watch: bool,
        /// With --watch: snapshots per second, > 0 (the server caps it at
        /// limits.max_watch_rate_hz).
        #[arg(long, value_name = "HZ", default_value_t = 2.0, requires = "watch")]
        rate: f64,
        /// With --watch: stop after N snapshots.
        #[arg(long, value_name = "N", requires = "watch")]
        count: Option<u64>,
        /// Print JSON (with --watch: one object per line) instead of the table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        server: ServerArgs,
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
        /// Frames per second per robot, 0.01 to 10000.
        #[arg(long, value_name = "HZ", default_value_t = 20.0)]
        rate: f64,
        /// Seconds of load that are measured, after --warmup (and the
        /// --ceiling-seconds before both).
        #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
        duration: f64,
        /// HTTP/2 connections to spread the streams over.
        #[arg(long, default_value_t = 8)]
        connections: usize,
        /// Prefix of the field ids it creates; a tag unique to the run follows
        /// (`load-<tag>-0`, …), so concurrent runs never collide.
        #[arg(long, default_value = "load-")]
        field_prefix: String,
        /// Seconds a robot keeps reconnecting to a server that went away before it
        /// fails for good (then the command exits non-zero).
        #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
        give_up_after: f64,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
        /// The server's process id, for its CPU time per frame (default: the process
        /// listening on the server's loopback port, if visible).
        #[arg(long, value_name = "PID")]
        server_pid: Option<u32>,
        /// Find the highest rate (frames/s per robot, doubling from --rate, then
        /// bisecting) that holds p99 ≤ 10 ms with every frame delivered; each trial
        /// runs --warmup plus --duration seconds.
        #[arg(long)]
        max: bool,
        /// Seconds of bare Health/Check calls before the load, at the same concurrency,
        /// whose rate is the ceiling the frames/s are reported against (0: skip).
        #[arg(long, value_name = "SECONDS", default_value_t = 2.0)]
        ceiling_seconds: f64,
        /// Beacon percepts in every frame, 1 to 63 (with the ball 64, the server's
        /// default limit): a heavy client, to measure what it costs the others.
        #[arg(long, value_name = "N", default_value_t = locus_client::load::DEFAULT_PERCEPTS_PER_FRAME)]
        percepts_per_frame: usize,
        /// How the robots' frame clocks stand against each other: `independent` (each
        /// robot starts at its own random phase within the period, as robots with
        /// their own cameras do) or `aligned` (all robots send in the same instant
        /// every period: the worst burst at this rate).
        #[arg(long, value_enum, default_value_t = ClockArg::Independent)]
        clocks: ClockArg,
        /// Seed of the independent clocks' phases.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Seconds of load before --duration whose frames are not measured (the
        /// streams opening, every filter's first frames); 0: measure from the start.
        #[arg(long, value_name = "SECONDS", default_value_t = 2.0)]
        warmup: f64,
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Fuzz a server on this machine (loopback only) with seeded hostile frames;
    /// prints answers by status and exits non-zero on an undocumented status, a
    /// non-finite number in an answer or a broken stream. Creates field fuzz-SEED
    /// and deletes it afterwards.
    Fuzz {
        /// Frames to send in all (1 to 10^9).
        #[arg(long, default_value_t = 100_000)]
        frames: u64,
        /// Seed of the frame generator: the same seed sends the same frames.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Robots fuzzed at once, each with its own stream (1 to 256).
        #[arg(long, default_value_t = 8)]
        streams: usize,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Push a recording of `locus-server --record` to a server again: creates its
    /// fields (as <id>-replay-<n> where the id is taken, seeded as the recorded ones),
    /// registers its robots and pushes the frames in the order the recording server
    /// applied them. With the recording server's seed and parameters the estimates
    /// come back identical; --compare reports how far they are.
    Replay {
        /// Recording files, in order (rotated files in name order continue each other).
        #[arg(value_name = "FILE", required = true)]
        files: Vec<PathBuf>,
        /// Play at this multiple of the recorded speed (> 0).
        #[arg(
            long,
            value_name = "X",
            default_value_t = 1.0,
            conflicts_with = "as_fast_as_possible"
        )]
        speed: f64,
        /// Push each frame as soon as the previous one is answered.
        #[arg(long)]
        as_fast_as_possible: bool,
        /// Compare the new estimates with the recorded ones (per robot and ball:
        /// median and max distance, identical count).
        #[arg(long)]
        compare: bool,
        /// Print the report as one JSON object (always with the comparison).
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Ask the server's standard health service whether it serves the Localization
    /// service: prints SERVING and exits 0, or NOT_SERVING and exits 3 (shutting
    /// down); exit 4 when there is no answer. For container health checks and scripts.
    Health {
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Print a shell completion script to stdout (e.g. `locus completions bash >
    /// ~/.local/share/bash-completion/completions/locus`). Offline.
    Completions {
        /// The shell.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
}

#[tokio::main]
async fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let (line, hint, code) = commands::describe(&e);
            eprintln!("error: {line}");
            if let Some(h) = hint {
                eprintln!("hint: {h}");
            }
            ExitCode::from(code)
        }
    }
}

/// The error a load run ends with when robots failed for good (`run`: the rate per
/// robot of the `--max` run they failed in).
fn failed_for_good(r: &locus_client::load::LoadReport, run: Option<f64>) -> anyhow::Error {
    let at = run.map_or(String::new(), |rate| {
        format!(" in the run at {rate:.1} Hz per robot")
    });
    anyhow::anyhow!(
        "{} of {} robots failed for good{at} (their server stayed away or refused them); first: {}",
        r.robots_failed,
        r.robots,
        r.first_failure.as_deref().unwrap_or("?")
    )
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Health { server } => {
            if server.connect().await?.serving().await? {
                println!("SERVING");
            } else {
                println!("NOT_SERVING");
                return Err(
                    locus_client::ClientError::from(tonic::Status::failed_precondition(
                        "health: the server is not serving (shutting down)",
                    ))
                    .into(),
                );
            }
        }
        Command::Fields {
            server,
            json,
            cluster,
        } if !cluster.is_empty() => {
            commands::cluster::fields(&cluster, &server.options()?, json).await?;
        }
        Command::Fields { server, json, .. } => {
            commands::read::fields(&mut server.connect().await?, json).await?;
        }
        Command::Field {
            field_id,
            server,
            json,
        } => {
            commands::read::field(&mut server.connect().await?, &field_id, json).await?;
        }
        Command::CreateField {
            field_id,
            preset,
            ball_fusion,
            server,
        } => {
            let mut client = server.connect().await?;
            let mode = match ball_fusion {
                BallFusion::PerceptRelations => {
                    locus_client::proto::BallFusionMode::PerceptRelations
                }
                BallFusion::BeliefMerge => locus_client::proto::BallFusionMode::BeliefMerge,
            };
            client.create_field(&field_id, &preset, mode).await?;
            println!("created field {field_id} ({preset})");
        }
        Command::DeleteField { field_id, server } => {
            let mut client = server.connect().await?;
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
            server,
        } => {
            if !(0.0..=1.0).contains(&noise) {
                return Err(UsageError("--noise must be in [0, 1]".into()).into());
            }
            let cam = commands::lines::camera(camera.as_deref())?;
            let mut client = server.connect().await?;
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
        Command::Sim(args) => commands::sim::sim(args).await?,
        Command::World {
            field_id,
            watch,
            rate,
            count,
            json,
            server,
        } => {
            if watch && !(rate.is_finite() && rate > 0.0) {
                return Err(UsageError("--rate must be a number of Hz > 0".into()).into());
            }
            let mut client = server.connect().await?;
            if watch {
                commands::read::watch(&mut client, &field_id, rate, count, json).await?;
            } else {
                commands::read::world(&mut client, &field_id, json).await?;
            }
        }
        Command::Load {
            fields,
            robots_per_field,
            rate,
            duration,
            connections,
            field_prefix,
            give_up_after,
            json,
            server_pid,
            max,
            ceiling_seconds,
            percepts_per_frame,
            clocks,
            seed,
            warmup,
            server,
        } => {
            locus_client::load::check_loopback(&server.server)
                .map_err(|e| UsageError(format!("--server: {e:#}")))?;
            if !(1..=63).contains(&percepts_per_frame) {
                return Err(UsageError("--percepts-per-frame must be in [1, 63]".into()).into());
            }
            let cfg = LoadConfig {
                connection: server.options()?,
                fields,
                robots_per_field,
                rate_hz: rate,
                duration: seconds("--duration", duration)?,
                connections,
                field_prefix,
                give_up_after: seconds("--give-up-after", give_up_after)?,
                server_pid,
                ceiling_duration: if ceiling_seconds == 0.0 {
                    std::time::Duration::ZERO
                } else {
                    seconds("--ceiling-seconds", ceiling_seconds)?
                },
                percepts_per_frame,
                clocks: match clocks {
                    ClockArg::Independent => RobotClocks::Independent { seed },
                    ClockArg::Aligned => RobotClocks::Aligned,
                },
                warmup: seconds("--warmup", warmup)?,
            };
            // A run of days is a typo; an Instant that far ahead may not exist.
            if !(cfg.duration > std::time::Duration::ZERO && duration <= 1e6 && warmup <= 1e6) {
                return Err(UsageError(
                    "--duration must be in (0, 10^6] and --warmup in [0, 10^6] seconds".into(),
                )
                .into());
            }
            if max {
                let search =
                    locus_client::load::run_max(&cfg, std::time::Duration::from_millis(10), 3)
                        .await?;
                for (rate, r) in &search.runs {
                    if json {
                        println!("{}", serde_json::json!({ "rate_hz": rate, "report": r }));
                    } else {
                        println!(
                            "rate {rate:.1} Hz × {} robots: {:.0} frames/s ({:.2}× ceiling {:.0}/s), \
                             p50 {} µs, p99 {} µs, {} failed",
                            r.robots,
                            r.frames_per_s,
                            r.share_of_ceiling,
                            r.ceiling_per_s,
                            r.latency_p50_us,
                            r.latency_p99_us,
                            r.robots_failed
                        );
                    }
                }
                if let Some((rate, r)) = search.failed_run() {
                    return Err(failed_for_good(r, Some(*rate)));
                }
                match search.best {
                    Some(rate) => {
                        println!("highest rate held at p99 ≤ 10 ms: {rate:.1} Hz per robot")
                    }
                    None => anyhow::bail!("not even --rate {:.1} Hz held p99 ≤ 10 ms", cfg.rate_hz),
                }
                return Ok(());
            }
            let r = run_load(&cfg).await?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "ceiling: bare Health/Check {:.0} calls/s at the same concurrency; frames/s = {:.2}× of it",
                    r.ceiling_per_s, r.share_of_ceiling
                );
                if r.ceiling_failures > 0 {
                    println!(
                        "warning: {} Health/Check calls of the ceiling failed: the ceiling is not the server's",
                        r.ceiling_failures
                    );
                }
                match r.server_cpu_us_per_frame {
                    Some(cpu) => println!(
                        "server CPU {cpu:.1} µs per frame (pid {})",
                        r.server_pid.unwrap_or_default()
                    ),
                    None => println!("server CPU per frame: unknown (pass --server-pid)"),
                }
                if let (Some(a), Some(b), Some(per)) = (
                    r.server_rss_before_kib,
                    r.server_rss_after_kib,
                    r.server_rss_per_robot_kib,
                ) {
                    println!(
                        "server RSS {a} KiB before the run, {b} KiB under load: {per:.1} KiB per robot"
                    );
                }
                println!(
                    "{} robots, {} frames in {:.1} s: {:.0} frames/s, {} errors",
                    r.robots, r.frames, r.elapsed_s, r.frames_per_s, r.errors
                );
                println!(
                    "latency p50 {} µs, p90 {} µs, p99 {} µs, max {} µs",
                    r.latency_p50_us, r.latency_p90_us, r.latency_p99_us, r.latency_max_us
                );
                println!(
                    "warm-up before it: {:.1} s, {} frames, latency p99 {} µs, max {} µs; clocks {}",
                    r.warmup_s,
                    r.warmup_frames,
                    r.warmup_latency_p99_us,
                    r.warmup_latency_max_us,
                    match r.clocks {
                        RobotClocks::Independent { seed } => format!("independent (seed {seed})"),
                        RobotClocks::Aligned => "aligned".into(),
                    }
                );
                println!(
                    "health prober (own connection, every {} ms): {} checks, p50 {} µs, p99 {} µs, max {} µs, {} failed",
                    locus_client::load::HEALTH_PROBE_PERIOD.as_millis(),
                    r.health_checks,
                    r.health_p50_us,
                    r.health_p99_us,
                    r.health_max_us,
                    r.health_failures
                );
                println!(
                    "reconnects {} (re-registered {}), longest downtime {:.2} s, {} frames sent again \
                     after an overload pushback, {} robots failed",
                    r.reconnects, r.reregistrations, r.max_downtime_s, r.pushbacks, r.robots_failed
                );
            }
            if r.robots_failed > 0 {
                return Err(failed_for_good(&r, None));
            }
        }
        Command::Fuzz {
            frames,
            seed,
            streams,
            json,
            server,
        } => {
            locus_client::load::check_loopback(&server.server)
                .map_err(|e| UsageError(format!("--server: {e:#}")))?;
            if !(1..=1_000_000_000).contains(&frames) || !(1..=256).contains(&streams) {
                return Err(UsageError(
                    "--frames must be in [1, 10^9] and --streams in [1, 256]".into(),
                )
                .into());
            }
            let cfg = FuzzConfig {
                connection: server.options()?,
                frames,
                seed,
                streams,
            };
            let r = run_fuzz(&cfg).await?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{} frames in {:.1} s ({:.0}/s)",
                    r.frames,
                    r.elapsed_s,
                    r.frames as f64 / r.elapsed_s.max(1e-9)
                );
                for (status, n) in &r.by_status {
                    println!("  {status:<20} {n}");
                }
                println!(
                    "undocumented statuses {}, non-finite answers {}, broken streams {}",
                    r.undocumented, r.non_finite, r.broken_streams
                );
                for f in &r.failures {
                    println!("  failure: {f}");
                }
            }
            if r.failed() {
                anyhow::bail!("fuzzing found failures");
            }
        }
        Command::Replay {
            files,
            speed,
            as_fast_as_possible,
            compare,
            json,
            server,
        } => {
            let pace = if as_fast_as_possible {
                locus_client::replay::Pace::AsFastAsPossible
            } else if speed.is_finite() && speed > 0.0 {
                locus_client::replay::Pace::Speed(speed)
            } else {
                return Err(UsageError("--speed must be a number > 0".into()).into());
            };
            let mut client = server.connect().await?;
            commands::replay::run(&mut client, &files, pace, compare, json).await?;
        }
        Command::Completions { shell } => {
            clap_complete::generate(shell, &mut Cli::command(), "locus", &mut std::io::stdout());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_arg_has_help(cmd: &clap::Command, path: &str) {
        for arg in cmd.get_arguments() {
            let id = arg.get_id().as_str();
            if id == "help" || id == "version" {
                continue;
            }
            assert!(
                arg.get_help().is_some() || arg.get_long_help().is_some(),
                "{path} {id} has no help"
            );
        }
        for sub in cmd.get_subcommands() {
            if sub.get_name() == "help" {
                continue;
            }
            assert!(
                sub.get_about().is_some(),
                "{path} {} has no help",
                sub.get_name()
            );
            every_arg_has_help(sub, &format!("{path} {}", sub.get_name()));
        }
    }

    #[test]
    fn the_command_line_is_consistent_and_documented() {
        Cli::command().debug_assert();
        every_arg_has_help(&Cli::command(), "locus");
    }

    /// Every `locus` command line in the README parses as written, and the README
    /// lists the exit statuses of --help.
    #[test]
    fn readme_commands_parse() {
        let readme = include_str!("../../README.md");
        let prefix = "cargo run --release -p locus-client -- ";
        let mut n = 0;
        for line in readme.lines() {
            let Some(rest) = line.trim().strip_prefix(prefix) else {
                continue;
            };
            let rest = rest.split(" > ").next().unwrap_or(rest);
            // A shell substitution ("$(cat FILE)") is one argument; a trailing `\`
            // continues the command on the next line (checked up to here).
            let mut rest = rest.trim_end_matches('\\').to_string();
            while let Some(start) = rest.find("\"$(") {
                let Some(len) = rest[start..].find(")\"") else {
                    break;
                };
                rest.replace_range(start..start + len + 2, "VALUE");
            }
            let args = std::iter::once("locus").chain(rest.split_whitespace());
            if let Err(e) = Cli::try_parse_from(args) {
                assert!(
                    matches!(
                        e.kind(),
                        clap::error::ErrorKind::DisplayHelp
                            | clap::error::ErrorKind::DisplayVersion
                    ),
                    "README: `{line}`: {e}"
                );
            }
            n += 1;
        }
        assert!(n >= 15, "only {n} commands found in the README");
        for line in EXIT_CODES.lines().skip(1) {
            let (code, what) = line.trim().split_once("  ").unwrap();
            assert!(
                readme.contains(&format!("| {code} | {}", what.trim())),
                "README lacks exit status {code}"
            );
        }
    }
}
