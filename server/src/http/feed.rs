//! A field's world for the monitor: one state (`/api/fields/{id}/world`) or a live
//! Server-Sent-Events feed of them (`/api/fields/{id}/feed`, event `world`), each the
//! `locus.v1.World` WatchWorld sends, as JSON, at `[http].feed_rate_hz`. A feed whose
//! field is deleted sends one `gone` event and ends; all feeds end on shutdown.

use super::{HttpError, HttpState};
use crate::metrics::OpenGauge;
use crate::service::world_message;
use crate::session::registry::FieldHandle;
use axum::Json;
use axum::extract::{Path, State};
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::{Stream, StreamExt};
use locus_proto::v1 as pb;
use std::sync::Arc;
use std::time::Duration;
use tokio::time::{Interval, MissedTickBehavior};

pub(crate) async fn world(
    State(state): State<HttpState>,
    Path(field_id): Path<String>,
) -> Result<Json<pb::World>, HttpError> {
    let handle = state.registry.get(&field_id)?;
    Ok(Json(world_message(
        &handle,
        state.settings.feed_particles as usize,
    )?))
}

/// One feed's state between two events.
struct Feed {
    handle: Arc<FieldHandle>,
    ticks: Interval,
    particles: usize,
    ended: bool,
    _open: OpenGauge,
}

pub(crate) async fn feed(
    State(state): State<HttpState>,
    Path(field_id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, axum::Error>>>, HttpError> {
    let handle = state.registry.get(&field_id)?;
    let mut ticks =
        tokio::time::interval(Duration::from_secs_f64(1.0 / state.settings.feed_rate_hz));
    ticks.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let start = Feed {
        handle,
        ticks,
        particles: state.settings.feed_particles as usize,
        ended: false,
        _open: OpenGauge::watcher("http"),
    };
    let events = futures::stream::unfold(start, |mut feed| async move {
        if feed.ended {
            return None;
        }
        feed.ticks.tick().await;
        let event = match world_message(&feed.handle, feed.particles) {
            Ok(world) => Event::default().event("world").json_data(&world),
            Err(e) => {
                feed.ended = true;
                Ok(Event::default().event("gone").data(e.to_string()))
            }
        };
        Some((event, feed))
    })
    .take_until(state.stop.cancelled_owned());
    Ok(Sse::new(events).keep_alive(KeepAlive::default()))
}
