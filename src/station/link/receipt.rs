//! Write receipts: a tick's drive commands counted until each has been written to its socket
//! (or dropped), so that the trial measures its latency to the last command written.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::Notify;

/// Counts one tick's drive commands until each has been written to its socket or dropped, so
/// that the trial measures its latency to the last command written.
#[derive(Debug, Default)]
pub struct WriteTally {
    state: Mutex<TallyState>,
    done: Notify,
}

#[derive(Debug, Default)]
struct TallyState {
    seq: u64,
    pending: usize,
    last_written: Option<Instant>,
}

impl WriteTally {
    fn lock(&self) -> std::sync::MutexGuard<'_, TallyState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Starts counting tick `seq`'s `n` commands (a tick still counting is forgotten).
    pub fn expect(&self, seq: u64, n: usize) {
        *self.lock() = TallyState {
            seq,
            pending: n,
            last_written: None,
        };
    }

    /// A receipt for one of tick `seq`'s commands (no allocation: a reference count).
    pub fn receipt(self: &Arc<Self>, seq: u64) -> WriteReceipt {
        WriteReceipt {
            tally: self.clone(),
            seq,
            settled: false,
        }
    }

    fn settle(&self, seq: u64, written: Option<Instant>) {
        let mut st = self.lock();
        if st.seq != seq || st.pending == 0 {
            return;
        }
        st.pending -= 1;
        if let Some(at) = written {
            st.last_written = Some(st.last_written.map_or(at, |l| l.max(at)));
        }
        if st.pending == 0 {
            drop(st);
            self.done.notify_one();
        }
    }

    /// Resolves when every command of tick `seq` is settled: the instant the last one was
    /// written (`None`: none was, or another tick started counting).
    pub async fn settled(self: Arc<Self>, seq: u64) -> Option<Instant> {
        loop {
            let notified = self.done.notified();
            {
                let st = self.lock();
                if st.seq != seq {
                    return None;
                }
                if st.pending == 0 {
                    return st.last_written;
                }
            }
            notified.await;
        }
    }
}

/// One command's share of a [`WriteTally`]: settled as written by the link's writer, or as
/// dropped when it is dropped unsettled (queue full, link gone).
#[derive(Debug)]
pub struct WriteReceipt {
    tally: Arc<WriteTally>,
    seq: u64,
    settled: bool,
}

impl WriteReceipt {
    /// The command's line has been written to the socket at `at`.
    pub fn written(mut self, at: Instant) {
        self.settled = true;
        self.tally.settle(self.seq, Some(at));
    }
}

impl Drop for WriteReceipt {
    fn drop(&mut self) {
        if !self.settled {
            self.tally.settle(self.seq, None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn a_tally_settles_when_every_command_is_written_or_dropped() {
        let tally = Arc::new(WriteTally::default());
        tally.expect(7, 3);
        let (a, b, c) = (tally.receipt(7), tally.receipt(7), tally.receipt(7));
        let t0 = Instant::now();
        let t1 = t0 + Duration::from_millis(1);
        b.written(t1);
        a.written(t0);
        let waiting = tokio::spawn(tally.clone().settled(7));
        drop(c); // dropped unsettled: counts as not written
        assert_eq!(waiting.await.unwrap(), Some(t1), "the last write");
        // a tick none of whose commands was written
        tally.expect(8, 1);
        drop(tally.receipt(8));
        assert_eq!(tally.clone().settled(8).await, None);
        // a receipt of an earlier tick changes nothing
        tally.expect(9, 1);
        tally.receipt(8).written(t0);
        let r = tally.receipt(9);
        r.written(t1);
        assert_eq!(tally.settled(9).await, Some(t1));
    }
}
