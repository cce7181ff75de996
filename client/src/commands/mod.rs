//! Subcommands of the `locus` binary that need more than a few lines, the server
//! flags of the commands that talk to one, and how errors are reported.

pub mod cluster;
pub mod lines;
pub mod read;
pub mod replay;
pub mod sim;
pub mod table;

use clap::Args;
use locus_client::{ClientError, ConnectOptions, LocusClient};
use std::path::PathBuf;
use std::time::Duration;

/// A bad value on the command line that clap could not catch (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Exit status of a usage error (clap's).
pub const EXIT_USAGE: u8 = 2;
/// Exit status when the server refused the request.
pub const EXIT_REFUSED: u8 = 3;
/// Exit status when there is no connection to the server.
pub const EXIT_CONNECTION: u8 = 4;

/// Where the server is: for the commands that talk to one.
#[derive(Debug, Clone, Args)]
pub struct ServerArgs {
    /// Server URL: http://HOST:PORT (plaintext), https://HOST:PORT (TLS, the server
    /// verified against --ca or else the webpki roots; never falls back to
    /// plaintext), or HOST:PORT (taken as http://).
    #[arg(long, value_name = "URL", default_value = "http://127.0.0.1:50051")]
    pub server: String,

    /// PEM CA certificate to verify an https:// server with.
    #[arg(long, value_name = "FILE")]
    pub ca: Option<PathBuf>,

    /// PEM client certificate, for a server that requires mutual TLS (with
    /// --client-key).
    #[arg(long, value_name = "FILE")]
    pub client_cert: Option<PathBuf>,

    /// PEM private key of --client-cert.
    #[arg(long, value_name = "FILE")]
    pub client_key: Option<PathBuf>,

    /// Bearer token sent with every call (a server with [[auth.tokens]] needs one).
    #[arg(
        long,
        value_name = "TOKEN",
        env = "LOCUS_TOKEN",
        hide_env_values = true
    )]
    pub token: Option<String>,

    /// Seconds (>= 0) to wait for the connection before giving up (exit status 4).
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub connect_timeout: f64,
}

impl ServerArgs {
    pub fn timeout(&self) -> Result<Duration, UsageError> {
        seconds("--connect-timeout", self.connect_timeout)
    }

    /// How to connect: the URL, the timeout, TLS files and the token. Commands that
    /// open several connections (`sim`, `load`, `fuzz`, `fields --cluster`) make
    /// every one of them, reconnects included, with these.
    pub fn options(&self) -> Result<ConnectOptions, UsageError> {
        Ok(ConnectOptions {
            url: self.server.clone(),
            timeout: self.timeout()?,
            ca: self.ca.clone(),
            client_cert: self.client_cert.clone(),
            client_key: self.client_key.clone(),
            token: self.token.clone().filter(|t| !t.is_empty()),
        })
    }

    pub async fn connect(&self) -> anyhow::Result<LocusClient> {
        Ok(self.options()?.connect().await?)
    }
}

/// A non-negative number of seconds from the command line, as a Duration.
pub fn seconds(flag: &str, value: f64) -> Result<Duration, UsageError> {
    Duration::try_from_secs_f64(value)
        .map_err(|_| UsageError(format!("{flag}: {value} is not a number of seconds >= 0")))
}

/// The one error line (outermost message, then each cause that adds something new),
/// a hint where one helps, and the exit status.
pub fn describe(e: &anyhow::Error) -> (String, Option<String>, u8) {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let msg = cause.to_string();
        if !parts.iter().any(|p| p.contains(&msg)) {
            parts.push(msg);
        }
    }
    let client = e.chain().find_map(|c| c.downcast_ref::<ClientError>());
    let usage = e.chain().any(|c| c.is::<UsageError>());
    let code = match client {
        _ if usage => EXIT_USAGE,
        Some(c) if c.is_usage() => EXIT_USAGE,
        Some(c) if c.is_connection_failure() => EXIT_CONNECTION,
        Some(ClientError::Status(_)) => EXIT_REFUSED,
        _ => 1,
    };
    (parts.join(": "), client.and_then(ClientError::hint), code)
}
