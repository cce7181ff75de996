//! Subcommands of the `locus` binary that need more than a few lines, the server
//! flags of the commands that talk to one, and how errors are reported.

pub mod cluster;
pub mod lines;
pub mod read;
pub mod sim;
pub mod table;

use clap::Args;
use locus_client::{ClientError, LocusClient};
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
    /// Server URL: http://HOST:PORT, or HOST:PORT (taken as http://). https:// (TLS)
    /// is refused: this build speaks plaintext gRPC only.
    #[arg(long, value_name = "URL", default_value = "http://127.0.0.1:50051")]
    pub server: String,

    /// Seconds (>= 0) to wait for the connection before giving up (exit status 4).
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub connect_timeout: f64,
}

impl ServerArgs {
    pub fn timeout(&self) -> Result<Duration, UsageError> {
        seconds("--connect-timeout", self.connect_timeout)
    }

    pub async fn connect(&self) -> anyhow::Result<LocusClient> {
        Ok(LocusClient::connect(&self.server, self.timeout()?).await?)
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
