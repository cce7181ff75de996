//! `locus replay`: pushes the frames of a recording (`locus-server --record`) to a
//! server again, in the order the recording server applied them, after creating its
//! fields (under new ids where the recorded ones are taken, seeded as the recorded
//! ones) and registering its robots; and compares the new estimates with the
//! recorded ones.
//!
//! With the recording server's seed and parameters every estimate comes back
//! identical (except the ball's `last_update_us`, a receive time), so a recording is a
//! regression test for filter changes.

pub mod compare;
pub mod recording;

use crate::{ClientError, LocusClient, proto};
use compare::{BallDiff, Comparison, RobotDiff};
use recording::{Item, Recording};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::{Duration, Instant};

/// How fast to push the frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// The recorded timing divided by this factor (1: real time).
    Speed(f64),
    /// Each frame as soon as the previous one is answered.
    AsFastAsPossible,
}

/// What a replay did, and with a comparison how far its estimates were from the
/// recorded ones.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    /// Recorded field id → the id it was replayed under.
    pub fields: BTreeMap<String, String>,
    pub robots: usize,
    pub frames: usize,
    /// Frames the server refused, with the first refusal.
    pub refused: usize,
    pub first_refusal: Option<String>,
    pub elapsed_s: f64,
    /// Estimates compared, and how many were identical.
    pub compared: usize,
    pub identical: usize,
    pub per_robot: Vec<RobotDiff>,
    pub ball: Vec<BallDiff>,
}

/// A field id on the target server that is free: the recorded one, else
/// `<id>-replay-<n>`.
async fn free_field_id(client: &mut LocusClient, recorded: &str) -> Result<String, ClientError> {
    let taken: BTreeSet<String> = client
        .list_fields()
        .await?
        .into_iter()
        .map(|f| f.field_id)
        .collect();
    if !taken.contains(recorded) {
        return Ok(recorded.to_string());
    }
    Ok((1..)
        .map(|n| format!("{recorded}-replay-{n}"))
        .find(|id| !taken.contains(id))
        .unwrap_or_default())
}

/// Replays `rec` on the server `client` talks to.
pub async fn replay(
    client: &mut LocusClient,
    rec: &Recording,
    pace: Pace,
) -> anyhow::Result<ReplayReport> {
    let mut fields: BTreeMap<String, String> = BTreeMap::new();
    let mut live: BTreeMap<String, String> = BTreeMap::new();
    let mut robots: BTreeSet<(String, String)> = BTreeSet::new();
    let mut robots_total = 0;
    // The replayed estimate of each (recorded field, robot), until its recorded one.
    let mut answers: HashMap<(String, String), proto::Estimate> = HashMap::new();
    let mut comparison = Comparison::default();
    let (mut frames, mut refused, mut first_refusal) = (0, 0, None);
    let start = Instant::now();
    let t0 = rec.items.first().map_or(0, |r| r.time_us);
    for r in &rec.items {
        if let Pace::Speed(x) = pace {
            let due = Duration::from_secs_f64(r.time_us.saturating_sub(t0) as f64 / 1e6 / x);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                tokio::time::sleep(wait).await;
            }
        }
        match &r.item {
            Item::Field(req) => {
                if live.contains_key(&req.field_id) {
                    continue; // the start of a later file repeats the fields alive
                }
                let id = free_field_id(client, &req.field_id).await?;
                let seed_id = if req.seed_id.is_empty() {
                    req.field_id.clone()
                } else {
                    req.seed_id.clone()
                };
                let create = proto::CreateFieldRequest {
                    field_id: id.clone(),
                    seed_id,
                    ..req.clone()
                };
                client
                    .raw()
                    .create_field(create)
                    .await
                    .map_err(ClientError::from)?;
                fields.insert(req.field_id.clone(), id.clone());
                live.insert(req.field_id.clone(), id);
            }
            Item::FieldDeleted(req) => {
                live.remove(&req.field_id);
                robots.retain(|(f, _)| f != &req.field_id);
            }
            Item::Registered(req) => {
                let Some(id) = live.get(&req.field_id) else {
                    continue;
                };
                if !robots.insert((req.field_id.clone(), req.robot_id.clone())) {
                    continue;
                }
                let register = proto::RegisterRobotRequest {
                    field_id: id.clone(),
                    ..req.clone()
                };
                client
                    .raw()
                    .register_robot(register)
                    .await
                    .map_err(ClientError::from)?;
                robots_total += 1;
            }
            Item::Reset(req) => {
                let Some(id) = live.get(&req.field_id) else {
                    continue;
                };
                let reset = proto::ResetRobotRequest {
                    field_id: id.clone(),
                    ..req.clone()
                };
                client
                    .raw()
                    .reset_robot(reset)
                    .await
                    .map_err(ClientError::from)?;
            }
            Item::Unregistered(req) => {
                let Some(id) = live.get(&req.field_id) else {
                    continue;
                };
                robots.remove(&(req.field_id.clone(), req.robot_id.clone()));
                client.unregister_robot(id, &req.robot_id).await?;
            }
            Item::Frame(frame) => {
                let Some(id) = live.get(&frame.field_id) else {
                    continue;
                };
                frames += 1;
                let push = proto::Frame {
                    field_id: id.clone(),
                    ..frame.clone()
                };
                match client.push_frame(push).await {
                    Ok(estimate) => {
                        answers.insert((frame.field_id.clone(), frame.robot_id.clone()), estimate);
                    }
                    Err(ClientError::Status(s)) => {
                        refused += 1;
                        first_refusal.get_or_insert_with(|| {
                            format!(
                                "{}/{} #{}: {}",
                                frame.field_id,
                                frame.robot_id,
                                frame.sequence,
                                crate::status_line(&s)
                            )
                        });
                    }
                    Err(e) => return Err(e.into()),
                }
            }
            Item::Estimate(recorded) => {
                let key = (recorded.field_id.clone(), recorded.robot_id.clone());
                if let Some(replayed) = answers.remove(&key)
                    && replayed.sequence == recorded.sequence
                {
                    comparison.add(&recorded.field_id, recorded, &replayed);
                }
            }
            Item::World(_) => {}
        }
    }
    let per_robot = comparison.robots();
    Ok(ReplayReport {
        fields,
        robots: robots_total,
        frames,
        refused,
        first_refusal,
        elapsed_s: start.elapsed().as_secs_f64(),
        compared: per_robot.iter().map(|r| r.estimates).sum(),
        identical: per_robot.iter().map(|r| r.identical).sum(),
        per_robot,
        ball: comparison.balls(),
    })
}
