//! The store: everything a restart must not lose (fields and maps, robots with their
//! localizer, settings and last pose, the ball), kept in an embedded redb file.
//!
//! - `snapshot`: the stored records (plain serde types, versioned);
//! - `redb_file`: the file and its one-transaction-per-snapshot writes;
//! - `restore`: the registry rebuilt at start, poses with their grown covariance.
//!
//! Snapshots are taken every `store.snapshot_interval_s` and at graceful shutdown, so
//! SIGKILL loses at most one interval. Configured `[[fields]]` are created once: the
//! store remembers their ids, so a field deleted through the API stays deleted, and a
//! field added to the config later is created at the next start.

mod redb_file;
mod restore;
mod snapshot;

use crate::config::{ServerConfig, StoreConfig};
use crate::session::registry::Registry;
use anyhow::Context;
use parking_lot::Mutex;
use redb_file::{SnapshotWrite, StoreFile};
use snapshot::{BallRecord, FORMAT_VERSION, FieldRecord, FieldState, RobotRecord, StoreMeta};
use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

fn unix_now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// What the file holds already, so a snapshot writes maps only for new fields.
struct Written {
    fields: BTreeSet<String>,
    meta: StoreMeta,
}

pub(crate) struct Store {
    file: StoreFile,
    written: Mutex<Written>,
}

impl Store {
    /// The store `config` names, or `None` for in-memory.
    pub fn open(config: &StoreConfig) -> anyhow::Result<Option<Self>> {
        let Some(dir) = config.dir() else {
            return Ok(None);
        };
        let file = StoreFile::open(&dir)?;
        Ok(Some(Self {
            file,
            written: Mutex::new(Written {
                fields: BTreeSet::new(),
                meta: StoreMeta::default(),
            }),
        }))
    }

    /// The registry as the store left it, plus the configured fields it has not seen.
    pub fn restore(&self, config: Arc<ServerConfig>) -> anyhow::Result<Registry> {
        let started = Instant::now();
        let stored = self.file.read_all()?;
        let (registry, restored, seen) = restore::restore_registry(config, &stored, unix_now_us())
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("restoring {}", self.file.path().display()))?;
        {
            let mut w = self.written.lock();
            w.fields = stored.fields.iter().map(|(id, _, _)| id.clone()).collect();
            w.meta = StoreMeta {
                version: FORMAT_VERSION,
                config_fields_seen: seen,
            };
        }
        info!(
            store = %self.file.path().display(),
            fields = restored.fields,
            robots = restored.robots,
            balls = restored.balls,
            config_fields_created = restored.config_fields_created,
            elapsed_ms = started.elapsed().as_secs_f64() * 1e3,
            "store restored"
        );
        Ok(registry)
    }

    /// Writes every live field's state (and the maps of new ones) in one transaction.
    pub fn snapshot(&self, registry: &Registry) -> anyhow::Result<()> {
        let mut written = self.written.lock();
        let taken_at_us = unix_now_us();
        let mut write = SnapshotWrite {
            meta: written.meta.clone(),
            ..SnapshotWrite::default()
        };
        let mut live = BTreeSet::new();
        for handle in registry.list() {
            let Ok(state) = handle.with_session(|s| {
                Ok(FieldState {
                    version: FORMAT_VERSION,
                    taken_at_us,
                    robots: s.robots().map(|(id, r)| RobotRecord::new(id, r)).collect(),
                    ball: BallRecord::new(s.ball()),
                })
            }) else {
                continue; // deleted while we looked
            };
            if !written.fields.contains(&handle.id) {
                write.new_fields.push((
                    handle.id.clone(),
                    FieldRecord {
                        version: FORMAT_VERSION,
                        map: (*handle.map).clone(),
                        fusion: handle.fusion,
                    },
                ));
            }
            live.insert(handle.id.clone());
            write.states.push((handle.id.clone(), state));
        }
        write.removed = written.fields.difference(&live).cloned().collect();
        self.file.write(&write)?;
        written.fields = live;
        Ok(())
    }

    /// Snapshots every `interval` until `stop` is cancelled.
    pub fn spawn_snapshots(
        self: Arc<Self>,
        registry: Arc<Registry>,
        interval: std::time::Duration,
        stop: CancellationToken,
    ) -> JoinHandle<()> {
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(interval);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            tick.tick().await; // the first tick is immediate
            loop {
                tokio::select! {
                    () = stop.cancelled() => break,
                    _ = tick.tick() => {}
                }
                let (store, registry) = (self.clone(), registry.clone());
                match tokio::task::spawn_blocking(move || store.snapshot(&registry)).await {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => warn!(error = %format!("{e:#}"), "snapshot failed"),
                    Err(e) => warn!(error = %e, "snapshot task failed"),
                }
            }
        })
    }
}
