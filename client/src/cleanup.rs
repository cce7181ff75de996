//! Commands that create fields clean up after themselves: their field ids carry a tag
//! unique to the run (so two runs of the same scenario never touch each other's
//! fields), and on Ctrl-C, SIGTERM or failure every field with the run's tag is deleted.

use crate::LocusClient;
use rand::Rng;

/// A short tag unique to this run: the process id, a count of the runs in this
/// process and 16 random bits, in hex.
pub fn run_tag() -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static RUNS: AtomicU32 = AtomicU32::new(0);
    let n = RUNS.fetch_add(1, Ordering::Relaxed);
    let r: u16 = rand::rng().random();
    format!("{:x}{n:x}{r:04x}", std::process::id())
}

/// Completes on Ctrl-C (SIGINT) or, on Unix, SIGTERM.
pub async fn interrupted() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}

/// Deletes every field whose id starts with `prefix` (best effort); returns how many.
pub async fn delete_fields_with_prefix(client: &mut LocusClient, prefix: &str) -> usize {
    let Ok(fields) = client.list_fields().await else {
        return 0;
    };
    let mut deleted = 0;
    for f in fields.iter().filter(|f| f.field_id.starts_with(prefix)) {
        if client.delete_field(&f.field_id).await.is_ok() {
            deleted += 1;
        }
    }
    deleted
}
