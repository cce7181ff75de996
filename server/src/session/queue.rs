//! A field's bounded queue of frames waiting for the compute pool (see `compute`).
//!
//! Bounded so that overload is answered at once (RESOURCE_EXHAUSTED) instead of by a
//! latency that grows without limit.

use crate::error::LocusError;
use crate::frame::FrameInput;
use crate::session::FrameOutcome;
use std::collections::VecDeque;

/// Receives a frame's outcome on the compute thread, with the field's session still
/// locked (so what it records keeps the order of applying).
pub(crate) type FrameDone = Box<dyn FnOnce(Result<FrameOutcome, LocusError>) + Send>;

/// One frame waiting to be applied.
pub(crate) struct FrameJob {
    pub robot_id: String,
    pub input: FrameInput,
    pub receive_time_us: u64,
    pub done: FrameDone,
}

/// The frames of one field waiting, and whether the field is on the pool's ready list.
#[derive(Default)]
pub(crate) struct FrameQueue {
    jobs: VecDeque<FrameJob>,
    scheduled: bool,
}

/// What `FrameQueue::push` did with a frame.
pub(crate) enum Pushed {
    /// Queued; the field must be put on the ready list (it was not on it).
    Schedule,
    /// Queued behind others; the field is already on the ready list.
    Queued,
}

impl FrameQueue {
    /// Queues `job` unless `capacity` frames already wait: then None (the job is
    /// dropped, its completion uncalled).
    pub fn push(&mut self, job: FrameJob, capacity: usize) -> Option<Pushed> {
        if self.jobs.len() >= capacity {
            return None;
        }
        self.jobs.push_back(job);
        if self.scheduled {
            Some(Pushed::Queued)
        } else {
            self.scheduled = true;
            Some(Pushed::Schedule)
        }
    }

    /// The oldest `most` waiting frames, oldest first.
    pub fn take(&mut self, most: usize) -> Vec<FrameJob> {
        let n = most.min(self.jobs.len());
        self.jobs.drain(..n).collect()
    }

    /// After a pass: true when frames arrived meanwhile (the field goes back on the
    /// ready list), else the field leaves the ready list.
    pub fn finish_pass(&mut self) -> bool {
        self.scheduled = !self.jobs.is_empty();
        self.scheduled
    }

    pub fn len(&self) -> usize {
        self.jobs.len()
    }
}

/// The refusal of a frame that found its field's queue full.
pub(crate) fn queue_full(field_id: &str, capacity: usize) -> LocusError {
    LocusError::Overloaded(format!(
        "field '{field_id}' already has {capacity} frames waiting to be applied, the limit \
         (limits.frame_queue_per_field): the server is overloaded, send less often"
    ))
}
