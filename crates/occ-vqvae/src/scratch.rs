//! Reused work buffers for the CPU kernels. A convolution needs a few buffers of megabytes that
//! live only during the call (the padded input grid, the full-width product): allocating them
//! zeroed each time wrote every value twice, once as a zero. A [`Scratch`] comes from a small
//! pool per thread and goes back to it when dropped, holding whatever values it held last.

use std::cell::RefCell;
use std::ops::{Deref, DerefMut};

/// Buffers a thread keeps for reuse at most; more are freed. (A buffer grows to the longest
/// length asked of it, so a pool holds at most this many of the largest buffers its thread uses.)
const POOL: usize = 16;

thread_local! {
    static FREE: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// A buffer of `len` values, borrowed from the thread's pool.
pub struct Scratch {
    buffer: Vec<f32>,
    len: usize,
}

impl Scratch {
    /// `len` values left from an earlier use, not zeroed: the caller writes every value before
    /// reading it.
    pub fn stale(len: usize) -> Self {
        // The free buffer that fits best: the smallest one long enough, else the longest.
        let mut buffer = FREE.with(|free| {
            let mut free = free.borrow_mut();
            let fits = (0..free.len()).filter(|&i| free[i].len() >= len).min_by_key(|&i| free[i].len());
            let pick = fits.or_else(|| (0..free.len()).max_by_key(|&i| free[i].len()));
            pick.map(|i| free.swap_remove(i)).unwrap_or_default()
        });
        if buffer.len() < len {
            buffer.resize(len, 0.0);
        }
        Self { buffer, len }
    }

    /// `len` zeros.
    pub fn zeroed(len: usize) -> Self {
        let mut scratch = Self::stale(len);
        scratch.fill(0.0);
        scratch
    }
}

impl Deref for Scratch {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.buffer[..self.len]
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.buffer[..self.len]
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let buffer = std::mem::take(&mut self.buffer);
        // A thread being torn down has no pool left; the buffer is freed then.
        let _ = FREE.try_with(|free| {
            let mut free = free.borrow_mut();
            if free.len() < POOL {
                free.push(buffer);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_returned_buffer_is_reused_with_its_values_and_zeroed_on_request() {
        let mut first = Scratch::stale(1000);
        first.fill(7.0);
        let address = first.as_ptr();
        drop(first);
        let second = Scratch::stale(600);
        assert_eq!((second.as_ptr(), second.len()), (address, 600));
        assert!(second.iter().all(|&v| v == 7.0));
        drop(second);
        let zeros = Scratch::zeroed(1200);
        assert_eq!(zeros.len(), 1200);
        assert!(zeros.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn buffers_held_at_once_are_distinct() {
        let (mut a, mut b) = (Scratch::zeroed(10), Scratch::zeroed(10));
        a[0] = 1.0;
        b[0] = 2.0;
        assert_eq!((a[0], b[0]), (1.0, 2.0));
    }
}
