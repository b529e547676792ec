//! Reading steps ahead of the trainer: a scoped thread runs `read(step)` for each step of a
//! range in order, at most `depth` steps ahead, and hands each over with the seconds it took.
//! A read that fails is handed over as its error; the thread then stops.

use std::ops::Range;
use std::sync::mpsc::{Receiver, sync_channel};
use std::thread::Scope;

use anyhow::{Result, anyhow};

/// The receiving end of [`ahead`].
pub struct Ahead<T> {
    steps: Receiver<(Result<T>, f64)>,
}

/// Starts reading `steps` on a thread of `scope`.
pub fn ahead<'scope, T, F>(
    scope: &'scope Scope<'scope, '_>,
    steps: Range<u64>,
    depth: usize,
    read: F,
) -> Ahead<T>
where
    T: Send + 'scope,
    F: Fn(u64) -> Result<T> + Send + 'scope,
{
    let (send, receive) = sync_channel(depth.max(1));
    scope.spawn(move || {
        for step in steps {
            let started = std::time::Instant::now();
            let read = read(step);
            let failed = read.is_err();
            // The trainer stopped (its receiver is gone), or this read failed: stop too.
            if send.send((read, started.elapsed().as_secs_f64())).is_err() || failed {
                return;
            }
        }
    });
    Ahead { steps: receive }
}

impl<T> Ahead<T> {
    /// The next step's data and the seconds its read took.
    pub fn next(&self) -> Result<(T, f64)> {
        let (read, seconds) =
            self.steps.recv().map_err(|_| anyhow!("the prefetch thread stopped before the last step"))?;
        Ok((read?, seconds))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hands_over_every_step_in_order_then_stops_at_an_error() {
        std::thread::scope(|scope| {
            let ahead = ahead(scope, 3..6, 1, |s| Ok(s * 10));
            let got: Vec<u64> = (0..3).map(|_| ahead.next().unwrap().0).collect();
            assert_eq!(got, [30, 40, 50]);
            assert!(ahead.next().is_err(), "no step after the range");
        });
        std::thread::scope(|scope| {
            let ahead =
                ahead(scope, 0..10, 2, |s| if s == 1 { Err(anyhow!("bad record {s}")) } else { Ok(s) });
            assert_eq!(ahead.next().unwrap().0, 0);
            assert_eq!(ahead.next().unwrap_err().to_string(), "bad record 1");
            assert!(ahead.next().is_err());
        });
    }

    #[test]
    fn a_trainer_that_stops_early_does_not_hang_the_thread() {
        std::thread::scope(|scope| {
            let ahead = ahead(scope, 0..1000, 1, Ok);
            assert_eq!(ahead.next().unwrap().0, 0);
            drop(ahead);
        });
    }
}
