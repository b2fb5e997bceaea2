//! The camera view's thread (feature `vision`): the camera worker offers a frame with its
//! detections at most `camera.view_fps` times a second ([`ViewFeeder::due`]); the thread
//! downscales it to `camera.view_width`, draws the annotations ([`ViewGeometry::draw`]),
//! JPEG-encodes it and publishes it into the [`CameraView`] slot. The hand-over holds one
//! frame, latest-wins: a frame offered while the previous one waits replaces it and counts a
//! drop, so the camera worker never waits for the view. Dropping the feeder stops the thread
//! and closes the view.

use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use opencv::core::Mat;
use opencv::prelude::*;

use super::view::CameraView;
use crate::vision::annotate::encode_jpeg;
use crate::vision::{MarkerDetection, MarkerPose, ViewGeometry};

/// A frame to draw.
#[derive(Debug)]
pub struct ViewJob {
    pub image: Mat,
    pub detections: Vec<MarkerDetection>,
    pub poses: Vec<MarkerPose>,
}

/// The hand-over between the camera worker and the view's thread: the frame waiting to be
/// drawn, and whether the feeder is gone.
#[derive(Debug, Default)]
struct Handover {
    job: Option<ViewJob>,
    closed: bool,
}

type Shared = Arc<(Mutex<Handover>, Condvar)>;

/// The camera worker's end of the view.
#[derive(Debug)]
pub struct ViewFeeder {
    shared: Shared,
    period: Duration,
    last: Option<Instant>,
    view: CameraView,
    thread: Option<JoinHandle<()>>,
}

impl ViewFeeder {
    /// Starts the view thread, or `None` when the view is off.
    pub fn start(view: &CameraView, geometry: ViewGeometry, quality: i32) -> Option<Self> {
        if !view.available() {
            return None;
        }
        let (fps, width) = view.rate_and_width();
        let shared: Shared = Arc::default();
        let (s2, v2) = (shared.clone(), view.clone());
        let thread = std::thread::Builder::new()
            .name("camera-view".into())
            .spawn(move || run(&s2, &v2, &geometry, width, quality))
            .map_err(
                |e| tracing::error!(error = %e, "camera view: no thread; the view stays empty"),
            )
            .ok()?;
        Some(Self {
            shared,
            period: Duration::from_secs_f64(1.0 / fps.max(1e-3)),
            last: None,
            view: view.clone(),
            thread: Some(thread),
        })
    }

    /// True (and the clock restarts) when a frame is due.
    pub fn due(&mut self) -> bool {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|l| now.duration_since(l) < self.period)
        {
            return false;
        }
        self.last = Some(now);
        true
    }

    /// Hands a frame over without waiting; replaces (and counts) one not yet drawn.
    pub fn offer(&self, job: ViewJob) {
        let (lock, cv) = &*self.shared;
        if let Ok(mut s) = lock.lock() {
            if s.job.replace(job).is_some() {
                self.view.count_drop();
            }
            cv.notify_one();
        }
    }
}

impl Drop for ViewFeeder {
    fn drop(&mut self) {
        let (lock, cv) = &*self.shared;
        if let Ok(mut s) = lock.lock() {
            s.closed = true;
            cv.notify_one();
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn next_job(shared: &Shared) -> Option<ViewJob> {
    let (lock, cv) = &**shared;
    let mut s = lock.lock().ok()?;
    loop {
        if let Some(j) = s.job.take() {
            return Some(j);
        }
        if s.closed {
            return None;
        }
        s = cv.wait(s).ok()?;
    }
}

fn run(shared: &Shared, view: &CameraView, geometry: &ViewGeometry, width: u32, quality: i32) {
    while let Some(job) = next_job(shared) {
        let w = i32::try_from(width).unwrap_or(i32::MAX);
        let drawn = geometry
            .draw(&job.image, w, &job.detections, &job.poses)
            .and_then(|img| Ok((img.cols(), img.rows(), encode_jpeg(&img, quality)?)));
        match drawn {
            Ok((w, h, jpeg)) => view.publish(w as u32, h as u32, jpeg),
            Err(e) => {
                if view.counts().errors == 0 {
                    tracing::warn!(error = %e, "camera view: frame not drawn");
                }
                view.count_error();
            }
        }
    }
    view.close();
}
