//! Reading a recording of `locus-server --record`: the messages of one or more MCAP
//! files in the order the server wrote them, decoded by their schema name, and the
//! server's parameters from the `locus.server` metadata.

use crate::proto;
use anyhow::Context;
use prost::Message;
use std::collections::BTreeMap;
use std::path::Path;

/// Name of the metadata record the server writes its seed and parameters into.
pub const SERVER_METADATA: &str = "locus.server";

/// One recorded message.
#[derive(Debug, Clone)]
pub enum Item {
    Field(proto::CreateFieldRequest),
    FieldDeleted(proto::DeleteFieldRequest),
    Registered(proto::RegisterRobotRequest),
    Reset(proto::ResetRobotRequest),
    Unregistered(proto::UnregisterRobotRequest),
    Frame(proto::Frame),
    Estimate(proto::Estimate),
    World(proto::World),
}

/// A message with the server time it was logged at, µs since the Unix epoch.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub time_us: u64,
    pub item: Item,
}

/// The messages of a recording and the server parameters it was made with.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub items: Vec<Recorded>,
    /// The `locus.server` metadata of the first file: `seed`, `config_toml`, `version`.
    pub server: BTreeMap<String, String>,
}

impl Recording {
    /// Reads `files` in the order given (rotated files in name order continue each
    /// other).
    pub fn read(files: &[impl AsRef<Path>]) -> anyhow::Result<Self> {
        let mut rec = Recording::default();
        for path in files {
            let path = path.as_ref();
            let buf = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            rec.add_file(&buf)
                .with_context(|| format!("{}: not a readable Locus recording", path.display()))?;
        }
        Ok(rec)
    }

    fn add_file(&mut self, buf: &[u8]) -> anyhow::Result<()> {
        if self.server.is_empty()
            && let Some(summary) = mcap::Summary::read(buf)?
        {
            for index in &summary.metadata_indexes {
                if index.name == SERVER_METADATA {
                    self.server = mcap::read::metadata(buf, index)?.metadata;
                }
            }
        }
        for message in mcap::MessageStream::new(buf)? {
            let message = message?;
            let data = message.data.as_ref();
            let schema = message
                .channel
                .schema
                .as_ref()
                .map_or("", |s| s.name.as_str());
            let item = match schema {
                "locus.v1.CreateFieldRequest" => Item::Field(Message::decode(data)?),
                "locus.v1.DeleteFieldRequest" => Item::FieldDeleted(Message::decode(data)?),
                "locus.v1.RegisterRobotRequest" => Item::Registered(Message::decode(data)?),
                "locus.v1.ResetRobotRequest" => Item::Reset(Message::decode(data)?),
                "locus.v1.UnregisterRobotRequest" => Item::Unregistered(Message::decode(data)?),
                "locus.v1.Frame" => Item::Frame(Message::decode(data)?),
                "locus.v1.Estimate" => Item::Estimate(Message::decode(data)?),
                "locus.v1.World" => Item::World(Message::decode(data)?),
                // Channels a later server version adds are not replayed.
                _ => continue,
            };
            self.items.push(Recorded {
                time_us: message.log_time / 1000,
                item,
            });
        }
        Ok(())
    }

    /// The server seed the recording was made with, if it says.
    pub fn seed(&self) -> Option<u64> {
        self.server.get("seed").and_then(|s| s.parse().ok())
    }

    /// Recorded frames.
    pub fn frames(&self) -> usize {
        self.items
            .iter()
            .filter(|r| matches!(r.item, Item::Frame(_)))
            .count()
    }
}
