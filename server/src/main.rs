//! `locus-server`: parses flags, loads the config, sets up logging and runs the server.

use anyhow::Context;
use clap::Parser;
use locus_server::config::ServerConfig;
use locus_server::telemetry::{self, ColorChoice, LogFormat};
use std::net::SocketAddr;
use std::path::PathBuf;

/// Locus: a gRPC localization server for robot teams.
///
/// Robots push camera frames (percepts and odometry); Locus answers with fused poses,
/// the shared ball and the teammates. With no flags it serves the built-in field
/// `default` (preset four-legged-2005) on 127.0.0.1:50051.
#[derive(Debug, Parser)]
#[command(name = "locus-server", version)]
struct Args {
    /// Address to listen on, HOST:PORT: an IP address (127.0.0.1:50051,
    /// [::1]:50051) or a host name (localhost:50051), bound to the first of its
    /// addresses that works, IPv4 before IPv6. Use 0.0.0.0:50051 or [::]:50051 to serve robots on the LAN; port
    /// 0 picks a free port (logged).
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:50051")]
    listen: String,

    /// TOML file; every section is optional: seed, [limits], [sensor_model.ball],
    /// [sensor_model.flag], [sensor_model.goal], [sensor_model.flag_ball],
    /// [sensor_model.goal_ball], [motion_noise], [ball_model], [mcl], [border_kalman],
    /// [record]
    /// and [[fields]] (fields to create at start). etc/default.toml lists every
    /// parameter with its default. Without [[fields]] the built-in `default` field is
    /// created.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,

    /// Record every applied frame with its estimate, the fields, robots and World
    /// snapshots as MCAP files in DIR (created if missing; overrides `[record] dir`).
    /// Files rotate by `[record] max_file_mb` and `max_file_s`; `locus replay` pushes
    /// them again.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,

    /// Log line format on stderr; RUST_LOG sets the levels (default: info).
    #[arg(long, value_enum, default_value = "text")]
    log_format: LogFormat,

    /// Colours in text log lines: auto colours only when stderr is a terminal and
    /// NO_COLOR is not set (to a non-empty value).
    #[arg(long, value_enum, default_value = "auto")]
    color: ColorChoice,
}

/// Binds the first address `listen` resolves to that accepts the bind.
async fn bind(listen: &str) -> anyhow::Result<tokio::net::TcpListener> {
    let mut addrs: Vec<SocketAddr> = tokio::net::lookup_host(listen)
        .await
        .with_context(|| format!("--listen {listen}: not a HOST:PORT that resolves"))?
        .collect();
    // IPv4 first, so that `localhost:50051` also serves the default client URL
    // http://127.0.0.1:50051.
    addrs.sort_by_key(|a| a.is_ipv6());
    let mut last = None;
    for addr in &addrs {
        match tokio::net::TcpListener::bind(addr).await {
            Ok(l) => return Ok(l),
            Err(e) => last = Some(anyhow::Error::new(e).context(format!("binding {addr}"))),
        }
    }
    Err(last
        .unwrap_or_else(|| anyhow::anyhow!("no addresses"))
        .context(format!("--listen {listen}")))
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    telemetry::init(args.log_format, args.color);
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading config {}", path.display()))?;
            ServerConfig::from_toml(&text)
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("in config {}", path.display()))?
        }
        None => ServerConfig::default(),
    };
    if let Some(dir) = &args.record {
        config.record.dir = dir.display().to_string();
    }
    let listener = bind(&args.listen).await?;
    tracing::info!(addr = %listener.local_addr()?, fields = config.fields.len(), "locus-server listening");
    locus_server::run(listener, config, locus_server::shutdown_signal()).await
}
