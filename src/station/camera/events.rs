//! What a camera source reports besides detections: stalls and recoveries (sent to the trial
//! the moment they happen, on a small bounded channel; a full channel drops and counts), and
//! the camera view slot. Bundled as [`CameraHooks`] for `camera::source::start_camera`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use futures_util::Stream;
use tokio::sync::mpsc;

use super::view::CameraView;

/// Capacity of the event channel (events are rare: one per stall and one per recovery).
const EVENTS: usize = 16;

/// A change in the camera's delivery of frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraEvent {
    /// No frame for tick `tick` within the stall timeout.
    Stalled {
        tick: u64,
        /// How long the frame was waited for (synthetic: since it was requested; live: since
        /// the last frame arrived), milliseconds.
        waited_ms: f64,
    },
    /// Frames are back, at tick `tick`.
    Recovered { tick: u64, stalled_ms: f64 },
}

/// The sending side, held by the camera source.
#[derive(Debug, Clone)]
pub struct CameraEvents {
    tx: mpsc::Sender<CameraEvent>,
    dropped: Arc<AtomicU64>,
}

impl CameraEvents {
    /// Sends without waiting; a full or closed channel counts a drop.
    pub fn send(&self, e: CameraEvent) {
        if self.tx.try_send(e).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Events that could not be delivered.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// A connected sender and the stream the trial reads.
pub fn channel() -> (CameraEvents, impl Stream<Item = CameraEvent>) {
    let (tx, rx) = mpsc::channel(EVENTS);
    let events = CameraEvents {
        tx,
        dropped: Arc::new(AtomicU64::new(0)),
    };
    let stream =
        futures_util::stream::unfold(rx, |mut rx| async move { rx.recv().await.map(|e| (e, rx)) });
    (events, stream)
}

/// What the trial hands a camera source.
#[derive(Debug, Clone)]
pub struct CameraHooks {
    pub events: CameraEvents,
    pub view: CameraView,
    /// The clock of the stall watchdog.
    pub clock: crate::station::time::Clock,
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::StreamExt;

    #[test]
    fn events_arrive_in_order_and_overflow_is_counted() {
        let (tx, stream) = channel();
        for tick in 0..EVENTS as u64 + 3 {
            tx.send(CameraEvent::Recovered {
                tick,
                stalled_ms: 1.0,
            });
        }
        assert_eq!(tx.dropped(), 3);
        drop(tx);
        let got: Vec<CameraEvent> = crate::station::block_on(stream.collect());
        assert_eq!(got.len(), EVENTS);
        assert_eq!(
            got[0],
            CameraEvent::Recovered {
                tick: 0,
                stalled_ms: 1.0
            }
        );
    }
}
