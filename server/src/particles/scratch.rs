//! Buffers an update needs only while it runs (log-weights, resampling picks, gather
//! space, retrodicted positions, cluster members), lent from a pool per thread instead
//! of kept in every filter. A server holds thousands of filters but runs at most one
//! update per compute thread at a time, and per-filter scratch was a large part of a
//! robot's resident memory (issue 12 asks for ≤ 64 KiB per robot).

use std::cell::RefCell;
use std::ops::{Deref, DerefMut};
use std::thread::LocalKey;

/// Buffers a thread keeps per element type; more loans at once simply allocate.
const KEPT_PER_THREAD: usize = 8;

thread_local! {
    static F64_BUFFERS: RefCell<Vec<Vec<f64>>> = const { RefCell::new(Vec::new()) };
    static INDEX_BUFFERS: RefCell<Vec<Vec<usize>>> = const { RefCell::new(Vec::new()) };
}

/// Element types with a pool.
pub(crate) trait Pooled: Sized + 'static {
    fn pool() -> &'static LocalKey<RefCell<Vec<Vec<Self>>>>;
}

impl Pooled for f64 {
    fn pool() -> &'static LocalKey<RefCell<Vec<Vec<Self>>>> {
        &F64_BUFFERS
    }
}

impl Pooled for usize {
    fn pool() -> &'static LocalKey<RefCell<Vec<Vec<Self>>>> {
        &INDEX_BUFFERS
    }
}

/// An empty buffer on loan from this thread's pool (its capacity from earlier use);
/// it goes back when dropped.
pub(crate) struct Loan<T: Pooled>(Vec<T>);

/// Borrows an empty buffer. Never panics: a pool that is busy or gone (thread
/// teardown) lends a new one.
pub(crate) fn borrow<T: Pooled>() -> Loan<T> {
    let v = T::pool()
        .try_with(|p| p.try_borrow_mut().ok().and_then(|mut p| p.pop()))
        .ok()
        .flatten()
        .unwrap_or_default();
    Loan(v)
}

impl<T: Pooled> Drop for Loan<T> {
    fn drop(&mut self) {
        let mut v = std::mem::take(&mut self.0);
        v.clear();
        let _ = T::pool().try_with(|p| {
            if let Ok(mut p) = p.try_borrow_mut()
                && p.len() < KEPT_PER_THREAD
            {
                p.push(v);
            }
        });
    }
}

impl<T: Pooled> Deref for Loan<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.0
    }
}

impl<T: Pooled> DerefMut for Loan<T> {
    fn deref_mut(&mut self) -> &mut Vec<T> {
        &mut self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_returned_buffer_is_lent_again_empty_with_its_capacity() {
        let ptr = {
            let mut a = borrow::<f64>();
            a.extend([1.0; 1000]);
            a.as_ptr()
        };
        let b = borrow::<f64>();
        assert!(b.is_empty());
        assert!(b.capacity() >= 1000);
        assert_eq!(b.as_ptr(), ptr);
    }

    #[test]
    fn loans_at_once_are_distinct_buffers_and_the_pool_stays_bounded() {
        let mut loans: Vec<Loan<usize>> = (0..3 * KEPT_PER_THREAD).map(|_| borrow()).collect();
        for (k, l) in loans.iter_mut().enumerate() {
            l.push(k);
        }
        for (k, l) in loans.iter().enumerate() {
            assert_eq!(l.as_slice(), &[k]);
        }
        drop(loans);
        assert_eq!(INDEX_BUFFERS.with(|p| p.borrow().len()), KEPT_PER_THREAD);
    }
}
