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
use std::sync::atomic::{AtomicBool, Ordering};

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
}

impl FieldHandle {
    /// Runs `f` with the session locked, or NOT_FOUND once the field was deleted.
    pub fn with_session<T>(
        &self,
        f: impl FnOnce(&mut FieldSession) -> Result<T, LocusError>,
    ) -> Result<T, LocusError> {
        let mut session = self.session.lock();
        if self.is_deleted() {
            return Err(LocusError::NotFound(format!(
                "field_id: field '{}' was deleted",
                self.id
            )));
        }
        f(&mut session)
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
}

impl Registry {
    /// An empty registry; `with_config_fields` also creates the configured fields.
    pub fn new(config: Arc<ServerConfig>) -> Self {
        Self {
            fields: RwLock::new(BTreeMap::new()),
            config,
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
        handle.deleted.store(true, Ordering::Release);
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
