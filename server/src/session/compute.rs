//! The compute pool: dedicated threads (not tokio's I/O workers) that run the filters.
//!
//! Each field has a bounded queue of frames (`FieldHandle::submit`). A field with
//! queued frames is put once on the pool's ready list; a compute thread takes it,
//! drains every frame the field holds at that moment and applies them in one pass
//! (`FieldSession::apply_frames`: one ball fusion for all of them), then answers each
//! frame through its own completion. A field that got more frames meanwhile goes to
//! the back of the ready list, so one busy field cannot starve the others.
//!
//! Why threads and not tokio tasks: a filter update takes tens of µs of pure CPU; run
//! on the I/O workers it delays every other connection's reads, writes and health
//! checks. The compute threads run at a lower priority (a positive nice) so that on a
//! small machine the I/O threads win the cores when both want them.

use crate::session::registry::FieldHandle;
use parking_lot::{Condvar, Mutex};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use tracing::{debug, warn};

/// Fields with queued frames, waiting for a compute thread.
#[derive(Default)]
pub(crate) struct ComputePool {
    ready: Mutex<VecDeque<Arc<FieldHandle>>>,
    wake: Condvar,
    stop: AtomicBool,
}

/// Owns the pool's threads: stops them when dropped (with the registry).
pub(crate) struct ComputeThreads {
    pool: Arc<ComputePool>,
}

impl ComputePool {
    /// Starts `threads` compute threads (0: one per available core) at niceness `nice`.
    pub fn start(threads: usize, nice: i32) -> (Arc<Self>, ComputeThreads) {
        let pool = Arc::new(Self::default());
        let n = if threads == 0 {
            std::thread::available_parallelism().map_or(2, |n| n.get())
        } else {
            threads
        };
        for i in 0..n {
            let p = pool.clone();
            let spawned = std::thread::Builder::new()
                .name(format!("locus-compute-{i}"))
                .spawn(move || {
                    lower_priority(nice);
                    p.run();
                });
            if let Err(e) = spawned {
                warn!(error = %e, "could not start a compute thread");
            }
        }
        (pool.clone(), ComputeThreads { pool })
    }

    /// Puts a field that just got its first queued frame on the ready list.
    pub fn schedule(&self, field: Arc<FieldHandle>) {
        self.ready.lock().push_back(field);
        self.wake.notify_one();
    }

    fn run(&self) {
        loop {
            let field = {
                let mut ready = self.ready.lock();
                loop {
                    if self.stop.load(Ordering::Acquire) {
                        return;
                    }
                    if let Some(f) = ready.pop_front() {
                        break f;
                    }
                    self.wake.wait(&mut ready);
                }
            };
            if field.run_queued() {
                self.schedule(field);
            }
        }
    }
}

impl Drop for ComputeThreads {
    fn drop(&mut self) {
        self.pool.stop.store(true, Ordering::Release);
        // Frames still queued are dropped with their fields: their completions are
        // dropped unanswered, which the service answers as UNAVAILABLE.
        self.pool.ready.lock().clear();
        self.pool.wake.notify_all();
    }
}

/// Lowers the calling thread's scheduling priority to `nice` (Linux: per thread).
#[cfg(target_os = "linux")]
fn lower_priority(nice: i32) {
    if nice == 0 {
        return;
    }
    // SAFETY: gettid and setpriority take plain integers and touch no memory of ours.
    let ok = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, nice) == 0
    };
    if !ok {
        debug!(nice, "could not lower a compute thread's priority");
    }
}

#[cfg(not(target_os = "linux"))]
fn lower_priority(nice: i32) {
    if nice != 0 {
        debug!(nice, "compute thread priority is only lowered on Linux");
    }
}
