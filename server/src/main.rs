//! `locus-server`: parses flags, loads the config, sets up logging and runs the server.

use anyhow::Context;
use clap::Parser;
use locus_server::config::ServerConfig;
use locus_server::telemetry::{self, ColorChoice, LogFormat};
use std::net::SocketAddr;
use std::path::PathBuf;

/// mimalloc (version 2, Cargo.toml) rather than glibc's malloc: the per-frame buffers
/// the I/O and compute threads allocate and free cost glibc ~9 % of the server's CPU
/// under load.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's purge delay 0 for a long-running server: freed pages go back to the OS
/// at once (version 2's 10 ms kept ~65 KiB resident per robot at 500 robots against
/// glibc's 56–59). Unless `MIMALLOC_PURGE_DELAY` is set, which this would override.
/// Called before any other thread exists.
fn tune_allocator() {
    // The bindings do not name `mi_option_purge_delay`: in mimalloc 2's `mi_option_e`
    // it follows `mi_option_eager_commit_delay` (38 options in all, checked here).
    const _: () = assert!(libmimalloc_sys::_mi_option_last == 38);
    const PURGE_DELAY: libmimalloc_sys::mi_option_t =
        libmimalloc_sys::mi_option_eager_commit_delay + 1;
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: no other thread runs yet; mi_option_set stores the value mimalloc
        // reads when it next purges.
        unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, 0) };
    }
}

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

    /// Address of the HTTP side, HOST:PORT like --listen: the live monitor at /,
    /// /metrics (Prometheus), /healthz and /readyz. `none` turns it off.
    #[arg(long, value_name = "HOST:PORT|none", default_value = "127.0.0.1:8080")]
    http: String,

    /// TOML file; every section is optional: seed, [limits], [sensor_model.ball],
    /// [sensor_model.flag], [sensor_model.goal], [sensor_model.flag_ball],
    /// [sensor_model.goal_ball], [motion_noise], [ball_model], [mcl], [border_kalman],
    /// [store], [record] and [[fields]] (fields to create at start). etc/default.toml lists every
    /// parameter with its default. Without [[fields]] the built-in `default` field is
    /// created.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,

    /// Directory of the embedded store (fields, robots and their last poses, the ball
    /// survive a restart), or `none` to keep everything in memory. Default: the
    /// config's `[store] data_dir`, else `./locus-data` (relative to the working
    /// directory).
    #[arg(long, value_name = "DIR|none")]
    data_dir: Option<String>,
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

    /// PEM certificate (chain) to serve TLS with; needs --tls-key. Overrides
    /// `[tls] cert`. Clients then connect with https://.
    #[arg(long, value_name = "FILE")]
    tls_cert: Option<PathBuf>,

    /// PEM private key of --tls-cert. Overrides `[tls] key`.
    #[arg(long, value_name = "FILE")]
    tls_key: Option<PathBuf>,

    /// PEM CA certificate: only clients with a certificate it signed may connect
    /// (mutual TLS). Overrides `[tls] client_ca`.
    #[arg(long, value_name = "FILE")]
    tls_client_ca: Option<PathBuf>,

    /// Serve a non-loopback --listen address with no [[auth.tokens]] configured
    /// (anyone who reaches the port may do anything). Without it the server refuses
    /// to start that way.
    #[arg(long)]
    allow_unauthenticated: bool,

    #[command(subcommand)]
    command: Option<Tool>,
}

#[derive(Debug, clap::Subcommand)]
enum Tool {
    /// Print the SHA-256 of a token read from stdin (one line; the newline is not
    /// part of it): the `sha256` of an [[auth.tokens]] entry.
    HashToken,
}

/// Reads one token from stdin and prints its hash.
fn hash_token() -> anyhow::Result<()> {
    let mut line = String::new();
    std::io::stdin()
        .read_line(&mut line)
        .context("reading the token from stdin")?;
    let token = line.trim_end_matches(['\r', '\n']);
    anyhow::ensure!(!token.is_empty(), "no token on stdin");
    println!("{}", locus_server::auth::hash_token(token));
    Ok(())
}

/// The binary's store directory when neither `--data-dir` nor `[store] data_dir` names one.
const DEFAULT_DATA_DIR: &str = "./locus-data";

/// Binds the first address `listen` (the value of `flag`) resolves to that accepts the bind.
async fn bind(flag: &str, listen: &str) -> anyhow::Result<tokio::net::TcpListener> {
    let mut addrs: Vec<SocketAddr> = tokio::net::lookup_host(listen)
        .await
        .with_context(|| format!("{flag} {listen}: not a HOST:PORT that resolves"))?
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
        .context(format!("{flag} {listen}")))
}

fn main() -> anyhow::Result<()> {
    tune_allocator();
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the runtime")?
        .block_on(run())
}

async fn run() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(Tool::HashToken) = args.command {
        return hash_token();
    }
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
    if args.tls_cert.is_some() {
        config.tls.cert = args.tls_cert;
    }
    if args.tls_key.is_some() {
        config.tls.key = args.tls_key;
    }
    if args.tls_client_ca.is_some() {
        config.tls.client_ca = args.tls_client_ca;
    }
    config.auth.allow_unauthenticated |= args.allow_unauthenticated;
    config.store.data_dir = match (args.data_dir, config.store.data_dir.as_str()) {
        (Some(flag), _) => flag,
        (None, "") => DEFAULT_DATA_DIR.to_string(),
        (None, file) => file.to_string(),
    };
    let listener = bind("--listen", &args.listen).await?;
    tracing::info!(
        addr = %listener.local_addr()?,
        fields = config.fields.len(),
        data_dir = %config.store.data_dir,
        tls = config.tls.enabled(),
        mutual_tls = config.tls.client_ca.is_some(),
        tokens = config.auth.tokens.len(),
        "locus-server listening"
    );
    if args.http == "none" {
        return locus_server::run(listener, config, locus_server::shutdown_signal()).await;
    }
    let http = bind("--http", &args.http)
        .await
        .context("the HTTP side: give another --http HOST:PORT, or --http none")?;
    tracing::info!(addr = %http.local_addr()?, "HTTP monitor and metrics listening");
    locus_server::run_with_http(listener, http, config, locus_server::shutdown_signal()).await
}
