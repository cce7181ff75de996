//! The store file: `locus.redb` in the data directory, three tables of JSON records
//! (fields, their state, the store's meta). A snapshot is one write transaction, so a
//! crash in the middle of it leaves the previous snapshot intact (redb commits are
//! atomic and durable).

use crate::store::snapshot::{FORMAT_VERSION, FieldRecord, FieldState, StoreMeta, StoredFields};
use anyhow::Context;
use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

const FIELDS: TableDefinition<&str, &[u8]> = TableDefinition::new("fields");
const STATES: TableDefinition<&str, &[u8]> = TableDefinition::new("field_states");
const META: TableDefinition<&str, &[u8]> = TableDefinition::new("meta");
const META_KEY: &str = "meta";

/// The file's name inside the data directory.
pub(crate) const FILE_NAME: &str = "locus.redb";

/// One snapshot's changes, written in one transaction.
#[derive(Debug, Default)]
pub(crate) struct SnapshotWrite {
    /// Fields not in the store yet (their map is written once).
    pub new_fields: Vec<(String, FieldRecord)>,
    /// Fields deleted since the last snapshot.
    pub removed: Vec<String>,
    /// Every live field's state.
    pub states: Vec<(String, FieldState)>,
    pub meta: StoreMeta,
}

pub(crate) struct StoreFile {
    db: Database,
    path: PathBuf,
}

fn encode(value: &impl Serialize) -> anyhow::Result<Vec<u8>> {
    Ok(serde_json::to_vec(value)?)
}

fn decode<T: DeserializeOwned>(what: &str, key: &str, bytes: &[u8]) -> anyhow::Result<T> {
    serde_json::from_slice(bytes).with_context(|| format!("store: {what} record '{key}'"))
}

fn check_version(what: &str, key: &str, version: u32) -> anyhow::Result<()> {
    anyhow::ensure!(
        version == FORMAT_VERSION,
        "store: {what} record '{key}' has format {version}, this server reads {FORMAT_VERSION}"
    );
    Ok(())
}

impl StoreFile {
    /// Opens (or creates) the store in `dir`, creating the directory.
    pub fn open(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating data directory {}", dir.display()))?;
        let path = dir.join(FILE_NAME);
        let db =
            Database::create(&path).with_context(|| format!("opening store {}", path.display()))?;
        Ok(Self { db, path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Everything the store holds; an empty store gives no fields and a default meta.
    pub fn read_all(&self) -> anyhow::Result<StoredFields> {
        let txn = self.db.begin_read()?;
        let mut out = StoredFields::default();
        let Ok(fields) = txn.open_table(FIELDS) else {
            // A new store: no table was written yet.
            return Ok(out);
        };
        let states = txn.open_table(STATES)?;
        if let Some(meta) = txn.open_table(META)?.get(META_KEY)? {
            out.meta = decode("meta", META_KEY, meta.value())?;
            check_version("meta", META_KEY, out.meta.version)?;
        }
        for entry in fields.iter()? {
            let (key, value) = entry?;
            let id = key.value().to_string();
            let record: FieldRecord = decode("field", &id, value.value())?;
            check_version("field", &id, record.version)?;
            let state = match states.get(id.as_str())? {
                Some(s) => {
                    let state: FieldState = decode("field state", &id, s.value())?;
                    check_version("field state", &id, state.version)?;
                    Some(state)
                }
                None => None,
            };
            out.fields.push((id, record, state));
        }
        Ok(out)
    }

    /// Writes one snapshot in one transaction.
    pub fn write(&self, snapshot: &SnapshotWrite) -> anyhow::Result<()> {
        let txn = self.db.begin_write()?;
        {
            let mut fields = txn.open_table(FIELDS)?;
            let mut states = txn.open_table(STATES)?;
            for id in &snapshot.removed {
                fields.remove(id.as_str())?;
                states.remove(id.as_str())?;
            }
            for (id, record) in &snapshot.new_fields {
                fields.insert(id.as_str(), encode(record)?.as_slice())?;
            }
            for (id, state) in &snapshot.states {
                states.insert(id.as_str(), encode(state)?.as_slice())?;
            }
            let mut meta = txn.open_table(META)?;
            meta.insert(META_KEY, encode(&snapshot.meta)?.as_slice())?;
        }
        txn.commit()?;
        Ok(())
    }
}
