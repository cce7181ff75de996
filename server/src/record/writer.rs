//! The file side of a recording, on a thread of its own: MCAP files in one directory,
//! rotated by size and age. Every file starts with the server's parameters (metadata
//! `locus.server`) and the fields and robots known at that moment, so each file can
//! be opened and replayed on its own.

use super::foxglove::{POSE_SCHEMA, SCENE_SCHEMA, pose_in_frame, scene};
use super::topics::{ESTIMATE_SCHEMA, estimate_topic, pose_topic, scene_topic, schema_name, topic};
use super::{Event, Stamped};
use crate::config::RecordConfig;
use mcap::records::{MessageHeader, Metadata};
use prost::Message;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// Name of the metadata record with the server's seed and parameters.
pub(crate) const SERVER_METADATA: &str = "locus.server";

/// Message bytes plus record overhead, roughly, for the size rotation.
const RECORD_OVERHEAD: u64 = 40;

/// What the writer needs beyond the events.
pub(crate) struct WriterSetup {
    pub dir: PathBuf,
    pub max_file_bytes: u64,
    pub max_file_age: Duration,
    /// Key–value pairs of the `locus.server` metadata record.
    pub server_metadata: BTreeMap<String, String>,
}

impl WriterSetup {
    pub fn new(config: &RecordConfig, dir: PathBuf, metadata: BTreeMap<String, String>) -> Self {
        Self {
            dir,
            max_file_bytes: (config.max_file_mb * 1e6) as u64,
            max_file_age: Duration::from_secs_f64(config.max_file_s),
            server_metadata: metadata,
        }
    }
}

/// The fields and robots alive now, written again at the start of every file.
#[derive(Default)]
struct Live {
    fields: BTreeMap<String, Event>,
    robots: BTreeMap<(String, String), Event>,
}

impl Live {
    fn track(&mut self, event: &Event) {
        match event {
            Event::Field(r) => {
                self.fields.insert(r.field_id.clone(), event.clone());
            }
            Event::FieldDeleted(r) => {
                self.fields.remove(&r.field_id);
                self.robots.retain(|(f, _), _| f != &r.field_id);
            }
            Event::Registered(r) => {
                self.robots
                    .insert((r.field_id.clone(), r.robot_id.clone()), event.clone());
            }
            Event::Unregistered(r) => {
                self.robots
                    .remove(&(r.field_id.clone(), r.robot_id.clone()));
            }
            _ => {}
        }
    }
}

/// One open MCAP file.
struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    bytes: u64,
    opened: Instant,
}

impl OpenFile {
    fn create(path: PathBuf, metadata: &BTreeMap<String, String>) -> mcap::McapResult<Self> {
        let file = BufWriter::new(File::create(&path)?);
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(file)?;
        writer.write_metadata(&Metadata {
            name: SERVER_METADATA.to_string(),
            metadata: metadata.clone(),
        })?;
        Ok(Self {
            path,
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            bytes: 0,
            opened: Instant::now(),
        })
    }

    fn channel(&mut self, topic: String, schema: &'static str) -> mcap::McapResult<u16> {
        if let Some(&id) = self.channels.get(&topic) {
            return Ok(id);
        }
        let schema_id = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema, "protobuf", schema_data(schema))?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, &topic, "protobuf", &BTreeMap::new())?;
        self.channels.insert(topic, id);
        Ok(id)
    }

    fn message(
        &mut self,
        topic: String,
        schema: &'static str,
        time_us: u64,
        data: &[u8],
    ) -> mcap::McapResult<()> {
        let channel_id = self.channel(topic, schema)?;
        self.sequence = self.sequence.wrapping_add(1);
        let time_ns = time_us.saturating_mul(1000);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: time_ns,
                publish_time: time_ns,
            },
            data,
        )?;
        self.bytes += data.len() as u64 + RECORD_OVERHEAD;
        Ok(())
    }

    /// Writes one event: a frame as its Frame message followed by its Estimate and
    /// the estimate's Foxglove pose; a World snapshot followed by its Foxglove scene.
    fn event(&mut self, e: &Stamped) -> mcap::McapResult<()> {
        let data = match &e.event {
            Event::Field(m) => m.encode_to_vec(),
            Event::FieldDeleted(m) => m.encode_to_vec(),
            Event::World(m) => m.encode_to_vec(),
            Event::Registered(m) => m.encode_to_vec(),
            Event::Reset(m) => m.encode_to_vec(),
            Event::Unregistered(m) => m.encode_to_vec(),
            Event::Frame { frame, .. } => frame.encode_to_vec(),
        };
        self.message(topic(&e.event), schema_name(&e.event), e.time_us, &data)?;
        if let Event::Frame { frame, estimate } = &e.event {
            self.message(
                estimate_topic(&frame.field_id, &frame.robot_id),
                ESTIMATE_SCHEMA,
                e.time_us,
                &estimate.encode_to_vec(),
            )?;
            if let Some(p) = pose_in_frame(estimate, e.time_us) {
                self.message(
                    pose_topic(&frame.field_id, &frame.robot_id),
                    POSE_SCHEMA,
                    e.time_us,
                    &p.encode_to_vec(),
                )?;
            }
        }
        if let Event::World(w) = &e.event {
            self.message(
                scene_topic(&w.field_id),
                SCENE_SCHEMA,
                e.time_us,
                &scene(w, e.time_us).encode_to_vec(),
            )?;
        }
        Ok(())
    }

    fn finish(mut self) {
        match self.writer.finish() {
            Ok(_) => info!(path = %self.path.display(), "recording file closed"),
            Err(e) => warn!(path = %self.path.display(), error = %e, "recording file not finished"),
        }
    }
}

/// The descriptor set a schema's messages decode with: the Foxglove schemas' for
/// `foxglove.*`, `locus.v1`'s for the rest.
fn schema_data(schema: &str) -> &'static [u8] {
    if schema.starts_with("foxglove.") {
        locus_proto::FOXGLOVE_DESCRIPTOR_SET
    } else {
        locus_proto::FILE_DESCRIPTOR_SET
    }
}

/// Writes events until told to stop (or every sender is gone), then closes the last file.
pub(crate) fn run(setup: WriterSetup, events: Receiver<Option<Stamped>>) {
    let started_s = super::now_us() / 1_000_000;
    let mut live = Live::default();
    let mut index = 0u32;
    let mut file: Option<OpenFile> = None;
    let mut failed = false;
    while let Ok(Some(e)) = events.recv() {
        live.track(&e.event);
        let full = file.as_ref().is_some_and(|f| {
            f.bytes >= setup.max_file_bytes || f.opened.elapsed() >= setup.max_file_age
        });
        if full && let Some(f) = file.take() {
            f.finish();
        }
        let opened_now = file.is_none();
        if opened_now {
            index += 1;
            match open(&setup, started_s, index, &live, e.time_us) {
                Ok(f) => {
                    failed = false;
                    file = Some(f);
                }
                Err(err) => {
                    if !failed {
                        warn!(dir = %setup.dir.display(), error = %err, "cannot open a recording file; events are lost until one opens");
                    }
                    failed = true;
                    continue;
                }
            }
        }
        let written = match (&e.event, file.as_mut()) {
            // A new file starts with the fields and robots alive, this one included.
            (Event::Field(_) | Event::Registered(_), _) if opened_now => Ok(()),
            (_, Some(f)) => f.event(&e),
            (_, None) => Ok(()),
        };
        if let Err(err) = written {
            warn!(error = %err, "recording write failed; starting a new file");
            if let Some(f) = file.take() {
                f.finish();
            }
        }
    }
    if let Some(f) = file.take() {
        f.finish();
    }
}

/// Opens file `index` and writes the fields and robots alive now into it.
fn open(
    setup: &WriterSetup,
    started_s: u64,
    index: u32,
    live: &Live,
    time_us: u64,
) -> mcap::McapResult<OpenFile> {
    let path = file_path(&setup.dir, started_s, index);
    let mut metadata = setup.server_metadata.clone();
    metadata.insert("file_index".into(), index.to_string());
    let mut f = OpenFile::create(path.clone(), &metadata)?;
    info!(path = %path.display(), "recording to a new file");
    for event in live.fields.values().chain(live.robots.values()) {
        f.event(&Stamped {
            time_us,
            event: event.clone(),
        })?;
    }
    Ok(f)
}

/// `DIR/locus-<start unix s>-<n>.mcap`: file names sort in recording order.
pub(crate) fn file_path(dir: &Path, started_s: u64, index: u32) -> PathBuf {
    dir.join(format!("locus-{started_s}-{index:04}.mcap"))
}
