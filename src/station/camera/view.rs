//! The annotated camera view's slot: the latest JPEG frame, latest-wins (a `watch` channel:
//! readers always get the newest frame, a frame nobody read before the next is simply
//! replaced), with counters. Compiles without the `vision` feature, where the view is always
//! unavailable and says why; with it, the camera's view thread (`view_render`)
//! publishes into it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use axum::body::Bytes;
use tokio::sync::watch;

use crate::config::{CameraSource, Config};

/// One annotated frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewFrame {
    /// Counts published frames from 1.
    pub seq: u64,
    pub width: u32,
    pub height: u32,
    pub jpeg: Bytes,
}

/// Counters of the view.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ViewCounts {
    /// Frames published.
    pub published: u64,
    /// Frames handed to the view thread and replaced before it drew them (it was busy).
    pub dropped: u64,
    /// Frames that failed to draw or encode.
    pub errors: u64,
}

#[derive(Debug)]
struct Inner {
    /// Why there is no view (`None`: the camera makes one).
    unavailable: Option<String>,
    fps: f64,
    width: u32,
    tx: watch::Sender<Option<Arc<ViewFrame>>>,
    closed: AtomicBool,
    published: AtomicU64,
    dropped: AtomicU64,
    errors: AtomicU64,
}

/// Handle on the view slot; cheap to clone (publisher and readers share it).
#[derive(Debug, Clone)]
pub struct CameraView(Arc<Inner>);

impl CameraView {
    fn new(unavailable: Option<String>, fps: f64, width: u32) -> Self {
        let (tx, _) = watch::channel(None);
        Self(Arc::new(Inner {
            unavailable,
            fps,
            width,
            tx,
            closed: AtomicBool::new(false),
            published: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            errors: AtomicU64::new(0),
        }))
    }

    /// A station without a camera view, and why.
    pub fn unavailable(reason: impl Into<String>) -> Self {
        Self::new(Some(reason.into()), 0.0, 0)
    }

    /// A view drawn at `fps` frames per second, `width` pixels wide.
    pub fn enabled(fps: f64, width: u32) -> Self {
        Self::new(None, fps, width)
    }

    /// The view `cfg` asks for: a camera source with images (feature `vision`) and
    /// `camera.view_fps > 0`.
    pub fn for_config(cfg: &Config) -> Self {
        let c = &cfg.camera;
        if matches!(c.source, CameraSource::Simulated | CameraSource::Poses) {
            return Self::unavailable(format!(
                "camera.source = \"{}\" tracks poses without images; the camera view \
                 needs a synthetic, device, file or url camera (a `vision` build)",
                c.source.as_str()
            ));
        }
        if !cfg!(feature = "vision") {
            return Self::unavailable("this swarmlab was built without the `vision` feature");
        }
        if c.view_fps <= 0.0 {
            return Self::unavailable("camera.view_fps = 0 turns the camera view off");
        }
        Self::enabled(c.view_fps, c.view_width)
    }

    /// Why there is no view; `None` when the camera makes one.
    pub fn unavailable_reason(&self) -> Option<&str> {
        self.0.unavailable.as_deref()
    }

    /// Whether the camera makes a view.
    pub fn available(&self) -> bool {
        self.0.unavailable.is_none()
    }

    /// Configured rate (frames per second) and width (pixels).
    pub fn rate_and_width(&self) -> (f64, u32) {
        (self.0.fps, self.0.width)
    }

    /// The newest frame, if one was published.
    pub fn latest(&self) -> Option<Arc<ViewFrame>> {
        self.0.tx.borrow().clone()
    }

    /// A receiver that sees each new frame (see [`CameraView::closed`] when it shows `None`).
    pub fn subscribe(&self) -> watch::Receiver<Option<Arc<ViewFrame>>> {
        self.0.tx.subscribe()
    }

    /// Publishes a frame (replacing the previous one); numbers it.
    pub fn publish(&self, width: u32, height: u32, jpeg: Vec<u8>) {
        let seq = self.0.published.fetch_add(1, Ordering::Relaxed) + 1;
        self.0.tx.send_replace(Some(Arc::new(ViewFrame {
            seq,
            width,
            height,
            jpeg: Bytes::from(jpeg),
        })));
    }

    /// The view thread stopped: readers are woken, see `None` and [`CameraView::closed`].
    pub fn close(&self) {
        self.0.closed.store(true, Ordering::Relaxed);
        self.0.tx.send_replace(None);
    }

    /// No more frames will come.
    pub fn closed(&self) -> bool {
        self.0.closed.load(Ordering::Relaxed)
    }

    pub fn count_drop(&self) {
        self.0.dropped.fetch_add(1, Ordering::Relaxed);
    }

    pub fn count_error(&self) {
        self.0.errors.fetch_add(1, Ordering::Relaxed);
    }

    pub fn counts(&self) -> ViewCounts {
        ViewCounts {
            published: self.0.published.load(Ordering::Relaxed),
            dropped: self.0.dropped.load(Ordering::Relaxed),
            errors: self.0.errors.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latest_wins_and_close_ends_readers() {
        let v = CameraView::enabled(5.0, 800);
        let mut rx = v.subscribe();
        assert!(v.latest().is_none());
        v.publish(8, 6, vec![1, 2]);
        v.publish(8, 6, vec![3]);
        let f = v.latest().unwrap();
        assert_eq!((f.seq, &f.jpeg[..]), (2, &[3u8][..]));
        assert!(rx.has_changed().unwrap());
        assert_eq!(rx.borrow_and_update().as_ref().unwrap().seq, 2);
        assert!(!v.closed());
        v.close();
        assert!(rx.borrow_and_update().is_none());
        assert!(v.closed());
        assert_eq!(v.counts().published, 2);
    }

    #[test]
    fn the_simulated_camera_has_no_view_and_says_why() {
        let cfg = Config::defaults().unwrap();
        let v = CameraView::for_config(&cfg);
        assert!(!v.available());
        assert!(v.unavailable_reason().unwrap().contains("simulated"));
    }
}
