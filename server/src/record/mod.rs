//! MCAP recording: every frame the server applies with the estimate it answered,
//! field creations and deletions, robot registrations, resets and removals, and World
//! snapshots at a configured rate — as `locus.v1` protobuf messages with the
//! descriptor set embedded as their schema, so Foxglove and the `mcap` tools read the
//! files and `locus replay` pushes the frames again. Beside them, the same snapshots
//! and estimates as Foxglove's scene and pose messages (`foxglove`), so Foxglove's 3D
//! panel draws the robots and the ball.
//!
//! The request path only hands an event to a bounded queue (`Recorder::record`, never
//! blocking); a writer thread (`writer`) owns the files. Events that find the queue
//! full are dropped, counted and logged. State-changing events are queued while the
//! field's session is locked, so each field's events are in the order the server
//! applied them — which is what makes a replay reproduce the estimates exactly.

pub(crate) mod foxglove;
pub(crate) mod topics;
mod world;
pub(crate) mod writer;

use crate::config::ServerConfig;
use crate::session::registry::{FieldHandle, Registry};
use locus_proto::convert::map_to_proto;
use locus_proto::v1 as pb;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

pub(crate) use crate::service::now_us;

/// Something the server did that a recording keeps.
#[derive(Debug, Clone)]
pub(crate) enum Event {
    Field(pb::CreateFieldRequest),
    FieldDeleted(pb::DeleteFieldRequest),
    Registered(pb::RegisterRobotRequest),
    Reset(pb::ResetRobotRequest),
    Unregistered(pb::UnregisterRobotRequest),
    /// An applied frame and the estimate that answered it (boxed: the largest).
    Frame {
        frame: Box<pb::Frame>,
        estimate: Box<pb::Estimate>,
    },
    World(pb::World),
}

/// An event with the server time it happened, µs since the Unix epoch.
#[derive(Debug, Clone)]
pub(crate) struct Stamped {
    pub time_us: u64,
    pub event: Event,
}

/// The request path's handle on a recording; `Recorder::off()` records nothing.
#[derive(Clone, Default)]
pub(crate) struct Recorder {
    inner: Option<Arc<Queue>>,
}

/// `None` tells the writer to close its file and stop.
struct Queue {
    tx: SyncSender<Option<Stamped>>,
    dropped: AtomicU64,
}

impl Recorder {
    pub fn off() -> Self {
        Self::default()
    }

    /// Queues `event` without waiting; drops it (counted, logged) when the queue is full.
    pub fn record(&self, event: impl FnOnce() -> Event) {
        let Some(q) = &self.inner else { return };
        let stamped = Stamped {
            time_us: now_us(),
            event: event(),
        };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            q.tx.try_send(Some(stamped))
        {
            let n = q.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                warn!(
                    dropped = n,
                    "recording queue full or closed: events dropped"
                );
            }
        }
    }

    /// Whether events are recorded (so callers can skip copying what would be dropped).
    pub fn is_on(&self) -> bool {
        self.inner.is_some()
    }

    /// Events dropped so far.
    pub fn dropped(&self) -> u64 {
        self.inner
            .as_ref()
            .map_or(0, |q| q.dropped.load(Ordering::Relaxed))
    }

    /// The event that creates `handle`'s field again, with its whole map.
    pub fn field(&self, handle: &FieldHandle) {
        self.record(|| Event::Field(create_field_request(handle)));
    }
}

fn create_field_request(handle: &FieldHandle) -> pb::CreateFieldRequest {
    pb::CreateFieldRequest {
        field_id: handle.id.clone(),
        source: Some(pb::create_field_request::Source::Map(map_to_proto(
            &handle.map,
        ))),
        ball_fusion: crate::service::convert::fusion_to_proto(handle.fusion),
        seed_id: handle.seed_id.clone(),
    }
}

/// A running recording: the recorder the service uses, the World snapshot task and
/// the writer thread. `finish` closes the last file.
pub(crate) struct Recording {
    pub recorder: Recorder,
    stop: CancellationToken,
    world: Option<tokio::task::JoinHandle<()>>,
    writer: std::thread::JoinHandle<()>,
}

/// Starts recording into `dir` (created if missing) and records the fields that
/// exist already.
pub(crate) fn start(
    dir: PathBuf,
    config: &ServerConfig,
    registry: Arc<Registry>,
) -> anyhow::Result<Recording> {
    std::fs::create_dir_all(&dir)
        .map_err(|e| anyhow::anyhow!("--record {}: {e}", dir.display()))?;
    let (tx, rx) = sync_channel(config.record.queue);
    let setup = writer::WriterSetup::new(&config.record, dir.clone(), server_metadata(config));
    let writer = std::thread::Builder::new()
        .name("locus-record".into())
        .spawn(move || writer::run(setup, rx))?;
    let recorder = Recorder {
        inner: Some(Arc::new(Queue {
            tx,
            dropped: AtomicU64::new(0),
        })),
    };
    for handle in registry.list() {
        recorder.field(&handle);
    }
    let stop = CancellationToken::new();
    let world = (config.record.world_rate_hz > 0.0).then(|| {
        tokio::spawn(world::snapshots(
            registry,
            recorder.clone(),
            config.record.world_rate_hz,
            config.record.world_particles as usize,
            stop.clone(),
        ))
    });
    info!(dir = %dir.display(), "recording");
    Ok(Recording {
        recorder,
        stop,
        world,
        writer,
    })
}

impl Recording {
    /// Stops the snapshots, lets the writer drain the queue and close its file.
    /// Recorders still held elsewhere (streams that outlive the grace period) only
    /// find a closed queue afterwards.
    pub async fn finish(self) {
        self.stop.cancel();
        if let Some(world) = self.world {
            let _ = world.await;
        }
        let dropped = self.recorder.dropped();
        let queue = self.recorder.inner.clone();
        let writer = self.writer;
        let _ = tokio::task::spawn_blocking(move || {
            if let Some(q) = queue {
                let _ = q.tx.send(None);
            }
            writer.join()
        })
        .await;
        info!(dropped, "recording finished");
    }
}

/// The `locus.server` metadata: what a replay needs to reproduce the estimates.
fn server_metadata(config: &ServerConfig) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    m.insert("seed".into(), config.seed.to_string());
    let mut params = config.clone();
    params.fields.clear();
    params.record = Default::default();
    m.insert(
        "config_toml".into(),
        toml::to_string(&params).unwrap_or_default(),
    );
    m
}
