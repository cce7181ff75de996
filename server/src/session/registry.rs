//! All field sessions of the server.
//!
//! The map of fields sits behind a read-write lock that is held only to look a field
//! up, add or remove it; each field's session has its own mutex, held for one update.
//! So different fields update in parallel and no global lock spans a filter update.

use crate::ball::fusion::BallFusionMode;
use crate::config::ServerConfig;
use crate::error::LocusError;
use crate::session::FieldSession;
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
        Self {
            fields: RwLock::new(BTreeMap::new()),
            config,
            robots: Arc::new(AtomicUsize::new(0)),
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
