//! World snapshots of every field at the recording's rate, on the `…/world` channels.

use super::{Event, Recorder};
use crate::service::convert::world;
use crate::session::registry::Registry;
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

pub(super) async fn snapshots(
    registry: Arc<Registry>,
    recorder: Recorder,
    rate_hz: f64,
    particles: usize,
    stop: CancellationToken,
) {
    let mut ticks = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            () = stop.cancelled() => return,
            _ = ticks.tick() => {}
        }
        for handle in registry.list() {
            if let Ok(w) = handle.with_session(|s| Ok(s.world(particles))) {
                let time = super::now_us();
                recorder.record(|| Event::World(world(&handle.id, &w, time)));
            }
        }
    }
}
