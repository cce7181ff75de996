//! All field sessions of the server.
//!
//! The map of fields sits behind a read-write lock that is held only to look a field
//! up, add or remove it; each field's session has its own mutex, held for one update.
//! So different fields update in parallel and no global lock spans a filter update.
//! Frames do not take the session lock on the request path: they go through the
//! field's bounded queue to the compute pool (`compute`), which applies them.

use crate::ball::fusion::BallFusionMode;
use crate::config::ServerConfig;
use crate::error::LocusError;
use crate::session::FieldSession;
use crate::session::compute::{ComputePool, ComputeThreads};
use crate::session::queue::{FrameJob, FrameQueue, Pushed, queue_full};
use crate::session::settings::SessionSettings;
use locus_field::ids::check_id;
use locus_field::map::FieldMap;
use locus_field::presets;
use parking_lot::{Mutex, RwLock};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use tokio_util::sync::CancellationToken;

/// Where a new field's map comes from.
#[derive(Debug, Clone)]
pub enum MapSource {
    Preset(String),
    Map(FieldMap),
}

/// One field: its immutable map and its serially updated session.
pub struct FieldHandle {
    pub id: String,
    /// The name its random generators are seeded from (its id unless created with
    /// another one).
    pub seed_id: String,
    pub map: Arc<FieldMap>,
    pub fusion: BallFusionMode,
    session: Mutex<FieldSession>,
    /// Frames waiting for the compute pool, at most `queue_capacity`.
    queue: Mutex<FrameQueue>,
    queue_capacity: usize,
    /// Most frames fused in one pass: 1 while recording, so that a replay (which
    /// applies a recording's frames one at a time) reproduces every estimate.
    frames_per_pass: usize,
    pool: Arc<ComputePool>,
    deleted: AtomicBool,
    /// Cancelled on deletion, so idle streams and watchers of the field end at once
    /// (and drop their hold on its memory) instead of at their next message.
    on_delete: CancellationToken,
}

impl FieldHandle {
    /// Runs `f` with the session locked, or NOT_FOUND once the field was deleted.
    pub fn with_session<T>(
        &self,
        f: impl FnOnce(&mut FieldSession) -> Result<T, LocusError>,
    ) -> Result<T, LocusError> {
        let mut session = self.session.lock();
        if self.is_deleted() {
            return Err(self.deleted_error());
        }
        f(&mut session)
    }

    /// Queues a frame for the compute pool; its outcome goes to `job.done` later.
    /// RESOURCE_EXHAUSTED at once when the field's queue is full, NOT_FOUND once the
    /// field was deleted (in both cases `job.done` is dropped uncalled).
    pub fn submit(self: &Arc<Self>, job: FrameJob) -> Result<(), LocusError> {
        if self.is_deleted() {
            return Err(self.deleted_error());
        }
        let (pushed, depth) = {
            let mut queue = self.queue.lock();
            let pushed = queue.push(job, self.queue_capacity);
            (pushed, queue.len())
        };
        match pushed {
            None => {
                crate::metrics::frame_shed(&self.id);
                Err(queue_full(&self.id, self.queue_capacity))
            }
            Some(pushed) => {
                crate::metrics::frame_queue_depth(&self.id, depth);
                if matches!(pushed, Pushed::Schedule) {
                    self.pool.schedule(self.clone());
                }
                Ok(())
            }
        }
    }

    /// One pass of the compute pool over this field: applies every queued frame (one
    /// ball fusion for all) and answers each. True when frames arrived meanwhile.
    pub(crate) fn run_queued(&self) -> bool {
        let (jobs, left) = {
            let mut queue = self.queue.lock();
            let jobs = queue.take(self.frames_per_pass);
            (jobs, queue.len())
        };
        crate::metrics::frame_queue_depth(&self.id, left);
        if !jobs.is_empty() {
            let mut session = self.session.lock();
            if self.is_deleted() {
                for job in jobs {
                    (job.done)(Err(self.deleted_error()));
                }
            } else {
                let frames: Vec<_> = jobs
                    .iter()
                    .map(|j| (j.robot_id.as_str(), &j.input, j.receive_time_us))
                    .collect();
                let outcomes = {
                    // The field's id on what the filters log while they work on it.
                    // (The ball's target: `RUST_LOG=locus_server::ball=debug` shows it.)
                    let _field =
                        tracing::debug_span!(target: "locus_server::ball", "fusion", field = %self.id)
                            .entered();
                    session.apply_frames(&frames)
                };
                crate::metrics::fusion_pass();
                for (job, outcome) in jobs.into_iter().zip(outcomes) {
                    (job.done)(outcome);
                }
            }
        }
        self.queue.lock().finish_pass()
    }

    /// The error every request on this field gets once it was deleted.
    pub fn deleted_error(&self) -> LocusError {
        LocusError::NotFound(format!("field_id: field '{}' was deleted", self.id))
    }

    /// Completes when the field is deleted.
    pub fn on_delete(&self) -> CancellationToken {
        self.on_delete.clone()
    }

    pub fn is_deleted(&self) -> bool {
        self.deleted.load(Ordering::Acquire)
    }

    pub fn robot_count(&self) -> usize {
        self.session.lock().robot_count()
    }
}

pub struct Registry {
    fields: RwLock<BTreeMap<String, Arc<FieldHandle>>>,
    config: Arc<ServerConfig>,
    /// Robots on all fields together (`limits.max_robots`).
    robots: Arc<AtomicUsize>,
    /// Where the fields' frames are applied; its threads stop with the registry.
    pool: Arc<ComputePool>,
    _threads: ComputeThreads,
}

/// A robot counted against `limits.max_robots` while a registration runs: released on
/// drop unless `keep` says the robot was registered.
pub struct RobotSlot {
    robots: Arc<AtomicUsize>,
    kept: bool,
}

impl RobotSlot {
    pub fn keep(mut self) {
        self.kept = true;
    }
}

impl Drop for RobotSlot {
    fn drop(&mut self) {
        if !self.kept {
            self.robots.fetch_sub(1, Ordering::AcqRel);
        }
    }
}

impl Registry {
    /// An empty registry; `with_config_fields` also creates the configured fields.
    pub fn new(config: Arc<ServerConfig>) -> Self {
        let limits = &config.limits;
        let (pool, threads) = ComputePool::start(limits.compute_threads, limits.compute_nice);
        Self {
            fields: RwLock::new(BTreeMap::new()),
            config,
            robots: Arc::new(AtomicUsize::new(0)),
            pool,
            _threads: threads,
        }
    }

    /// A registry holding the fields the configuration lists.
    pub fn with_config_fields(config: Arc<ServerConfig>) -> Result<Self, LocusError> {
        let registry = Self::new(config.clone());
        for f in &config.fields {
            let map = f
                .resolve_map()
                .map_err(|reason| LocusError::invalid("fields", reason))?;
            registry.create_field(&f.id, MapSource::Map(map), f.ball_fusion)?;
        }
        Ok(registry)
    }

    pub fn config(&self) -> &ServerConfig {
        &self.config
    }

    /// A slot for one more robot, or RESOURCE_EXHAUSTED at `limits.max_robots`.
    pub fn reserve_robot(&self) -> Result<RobotSlot, LocusError> {
        let max = self.config.limits.max_robots;
        let before = self.robots.fetch_add(1, Ordering::AcqRel);
        let slot = RobotSlot {
            robots: self.robots.clone(),
            kept: false,
        };
        if before >= max {
            return Err(LocusError::ResourceExhausted(format!(
                "server already has {max} robots, the limit"
            )));
        }
        Ok(slot)
    }

    /// `n` robots are gone (unregistered, or their field deleted).
    pub fn release_robots(&self, n: usize) {
        self.robots.fetch_sub(n, Ordering::AcqRel);
    }

    pub fn create_field(
        &self,
        field_id: &str,
        source: MapSource,
        fusion: BallFusionMode,
    ) -> Result<Arc<FieldHandle>, LocusError> {
        self.create_field_seeded(field_id, field_id, source, fusion)
    }

    /// Creates a field whose random generators are seeded from `seed_id` instead of
    /// its own id, so a replay under a new id reproduces a recorded field.
    pub fn create_field_seeded(
        &self,
        field_id: &str,
        seed_id: &str,
        source: MapSource,
        fusion: BallFusionMode,
    ) -> Result<Arc<FieldHandle>, LocusError> {
        check_id("field_id", field_id)?;
        check_id("seed_id", seed_id)?;
        let map = match source {
            MapSource::Preset(name) => {
                presets::lookup(&name).map_err(|e| LocusError::invalid("preset", e))?
            }
            MapSource::Map(map) => {
                map.validate()?;
                map
            }
        };
        let limits = &self.config.limits;
        let settings = SessionSettings::for_field(&self.config, seed_id);
        let map = Arc::new(map);
        let handle = Arc::new(FieldHandle {
            id: field_id.to_string(),
            seed_id: seed_id.to_string(),
            map: map.clone(),
            fusion,
            session: Mutex::new(FieldSession::new(map, fusion, settings)),
            queue: Mutex::new(FrameQueue::default()),
            queue_capacity: limits.frame_queue_per_field,
            frames_per_pass: if self.config.record.dir.is_empty() {
                usize::MAX
            } else {
                1
            },
            pool: self.pool.clone(),
            deleted: AtomicBool::new(false),
            on_delete: CancellationToken::new(),
        });
        let mut fields = self.fields.write();
        if fields.contains_key(field_id) {
            return Err(LocusError::AlreadyExists(format!(
                "field_id: field '{field_id}' already exists"
            )));
        }
        if fields.len() >= limits.max_fields {
            return Err(LocusError::ResourceExhausted(format!(
                "server already has {} fields, the limit",
                limits.max_fields
            )));
        }
        fields.insert(field_id.to_string(), handle.clone());
        Ok(handle)
    }

    /// The field `field_id`: INVALID_ARGUMENT for a malformed id, NOT_FOUND for an
    /// unknown one.
    pub fn get(&self, field_id: &str) -> Result<Arc<FieldHandle>, LocusError> {
        check_id("field_id", field_id)?;
        self.fields
            .read()
            .get(field_id)
            .cloned()
            .ok_or_else(|| LocusError::NotFound(format!("field_id: no field '{field_id}'")))
    }

    /// All fields in id order.
    pub fn list(&self) -> Vec<Arc<FieldHandle>> {
        self.fields.read().values().cloned().collect()
    }

    pub fn delete(&self, field_id: &str) -> Result<(), LocusError> {
        check_id("field_id", field_id)?;
        let handle = self
            .fields
            .write()
            .remove(field_id)
            .ok_or_else(|| LocusError::NotFound(format!("field_id: no field '{field_id}'")))?;
        // Under the session lock: no registration slips in between.
        let robots = {
            let session = handle.session.lock();
            handle.deleted.store(true, Ordering::Release);
            session.robot_count()
        };
        self.release_robots(robots);
        handle.on_delete.cancel();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FrameInput;
    use crate::localizer::{LocalizerKind, RobotSetup};
    use crate::session::FrameOutcome;
    use std::sync::mpsc;

    /// A job for robot `r` with `sequence` whose outcome goes to `tx`.
    fn job(
        robot: &str,
        sequence: u64,
        tx: &mpsc::Sender<(u64, Result<FrameOutcome, LocusError>)>,
    ) -> FrameJob {
        let tx = tx.clone();
        FrameJob {
            robot_id: robot.into(),
            input: FrameInput {
                sequence,
                capture_time_us: sequence * 33_333,
                ..Default::default()
            },
            receive_time_us: 0,
            done: Box::new(move |outcome| {
                let _ = tx.send((sequence, outcome));
            }),
        }
    }

    /// A registry under `config` with one field "f" on the default preset (the
    /// registry is returned too: it owns the compute threads).
    fn field_f(config: ServerConfig) -> (Registry, Arc<FieldHandle>) {
        let reg = Registry::new(Arc::new(config));
        let f = reg
            .create_field(
                "f",
                MapSource::Preset("four-legged-2005".into()),
                BallFusionMode::default(),
            )
            .unwrap();
        (reg, f)
    }

    #[test]
    fn a_full_queue_sheds_at_once_and_every_accepted_frame_is_answered_in_order() {
        let capacity = 4;
        let mut config = ServerConfig::default();
        config.limits.frame_queue_per_field = capacity;
        config.limits.compute_threads = 1;
        let (_reg, f) = field_f(config);
        f.with_session(|s| {
            s.register("a", "", RobotSetup::new(LocalizerKind::Mcl, None))
                .map(|_| ())
        })
        .unwrap();
        let (tx, rx) = mpsc::channel();
        // While the session is held the compute thread cannot finish a pass, so only
        // one pass's frames (at most a full queue) leave the queue: it is full again
        // after at most twice its capacity.
        let (accepted, shed) = {
            let _held = f.session.lock();
            let mut accepted = Vec::new();
            let mut shed = None;
            for sequence in 1..=(2 * capacity as u64 + 1) {
                match f.submit(job("a", sequence, &tx)) {
                    Ok(()) => accepted.push(sequence),
                    Err(e) => {
                        shed = Some(e);
                        break;
                    }
                }
            }
            (accepted, shed)
        };
        let shed = shed.expect("a full queue refuses the frame");
        assert!(
            matches!(&shed, LocusError::Overloaded(m) if m.contains("limits.frame_queue_per_field")),
            "{shed:?}"
        );
        assert!(
            (capacity..=2 * capacity).contains(&accepted.len()),
            "{accepted:?}"
        );
        // Every accepted frame is answered, in order, with its own sequence.
        let answers: Vec<_> = accepted.iter().map(|_| rx.recv().unwrap()).collect();
        for ((sequence, outcome), expected) in answers.iter().zip(&accepted) {
            assert_eq!(sequence, expected);
            assert_eq!(outcome.as_ref().unwrap().sequence, *expected);
        }
        // The queue takes frames again.
        f.submit(job("a", 100, &tx)).unwrap();
        assert_eq!(rx.recv().unwrap().1.unwrap().sequence, 100);
    }

    #[test]
    fn frames_queued_when_their_field_is_deleted_are_answered_not_found() {
        let (_reg, f) = field_f(ServerConfig::default());
        let (tx, rx) = mpsc::channel();
        {
            let _held = f.session.lock();
            f.submit(job("a", 1, &tx)).unwrap();
            f.deleted.store(true, Ordering::Release);
        }
        assert!(matches!(rx.recv().unwrap().1, Err(LocusError::NotFound(_))));
        assert!(matches!(
            f.submit(job("a", 2, &tx)),
            Err(LocusError::NotFound(_))
        ));
    }

    #[test]
    fn create_get_list_delete() {
        let reg = Registry::with_config_fields(Arc::new(ServerConfig::default())).unwrap();
        assert_eq!(reg.list().len(), 1);
        let f = reg
            .create_field(
                "walled",
                MapSource::Preset("middle-size-2001".into()),
                BallFusionMode::BeliefMerge,
            )
            .unwrap();
        assert_eq!(f.map.walls.len(), 6);
        assert!(matches!(
            reg.create_field(
                "walled",
                MapSource::Preset("four-legged-2005".into()),
                BallFusionMode::default()
            ),
            Err(LocusError::AlreadyExists(_))
        ));
        assert!(matches!(
            reg.create_field("x", MapSource::Preset("nope".into()), BallFusionMode::default()),
            Err(LocusError::InvalidArgument { ref field, .. }) if field == "preset"
        ));
        let ids: Vec<_> = reg.list().iter().map(|f| f.id.clone()).collect();
        assert_eq!(ids, ["default", "walled"]);
        reg.delete("walled").unwrap();
        assert!(f.is_deleted());
        assert!(matches!(
            f.with_session(|_| Ok(())),
            Err(LocusError::NotFound(_))
        ));
        assert!(matches!(reg.get("walled"), Err(LocusError::NotFound(_))));
        assert!(matches!(reg.delete("walled"), Err(LocusError::NotFound(_))));
    }
}
