//! Frame capture from a camera device, video file or stream URL, with stall detection.
//!
//! [`Capture::open`] fails at start with a clear [`CaptureError`] when the device is missing or
//! the stream unreadable (it reads one probe frame). [`Capture::next_event`] returns the next
//! timestamped [`CameraFrame`], skipping (and counting) frames of the wrong size or corrupt frames,
//! and reports [`CaptureEvent::Stalled`] once no frame has arrived for the stall timeout.
//! [`StallMonitor`] is the same watchdog for a caller whose read blocks in another thread.

use crate::vision::config::{CaptureSource, VisionConfig};
use opencv::core::{self, Mat};
use opencv::prelude::*;
use opencv::videoio;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant, SystemTime};
use thiserror::Error;

/// Capture errors.
#[derive(Debug, Error)]
pub enum CaptureError {
    /// OpenCV failed.
    #[error("OpenCV error: {0}")]
    OpenCv(#[from] opencv::Error),
    /// No camera at this index.
    #[error("camera device {0} not found or cannot be opened (is it connected? try `v4l2-ctl --list-devices`)")]
    DeviceNotFound(i32),
    /// The video file does not exist.
    #[error("video file {0} does not exist")]
    FileNotFound(String),
    /// The source exists but OpenCV cannot open it.
    #[error("cannot open video source {0} (unsupported format or unreachable stream)")]
    OpenFailed(String),
    /// The source opened but delivered no usable frame.
    #[error(
        "video source {source_name} opened but delivered no usable frame within {timeout_ms} ms"
    )]
    NoFrames {
        /// Source description.
        source_name: String,
        /// Probe timeout.
        timeout_ms: u64,
    },
}

/// A captured frame.
#[derive(Debug)]
pub struct CameraFrame {
    /// The image (as delivered, normally 8-bit BGR).
    pub image: Mat,
    /// Sequence number of accepted frames, from 0.
    pub seq: u64,
    /// Monotonic capture time.
    pub captured_at: Instant,
    /// Wall-clock capture time.
    pub timestamp: SystemTime,
}

/// Why a frame was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SkipReason {
    /// Size differs from the configured resolution.
    WrongSize {
        /// Width received.
        width: i32,
        /// Height received.
        height: i32,
    },
    /// Empty, or not 8-bit with 1, 3 or 4 channels.
    Corrupt,
}

/// What [`Capture::next_event`] saw.
#[derive(Debug)]
pub enum CaptureEvent {
    /// A good frame.
    Frame(CameraFrame),
    /// A frame was skipped (and counted).
    Skipped(SkipReason),
    /// No frame for longer than the stall timeout (reported once per stall).
    Stalled {
        /// Time since the last good frame.
        since_last: Duration,
    },
    /// A file source reached its end.
    EndOfStream,
}

/// Capture counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CaptureStats {
    /// Accepted frames.
    pub frames: u64,
    /// Frames skipped for their size.
    pub wrong_size: u64,
    /// Frames skipped as corrupt.
    pub corrupt: u64,
    /// Stalls reported.
    pub stalls: u64,
}

/// Watchdog: reports a stall when no frame arrived within the timeout, once per stall.
#[derive(Debug, Clone)]
pub struct StallMonitor {
    timeout: Duration,
    last: Instant,
    stalled: bool,
}

impl StallMonitor {
    /// A monitor whose clock starts now.
    pub fn new(timeout: Duration, now: Instant) -> Self {
        Self {
            timeout,
            last: now,
            stalled: false,
        }
    }

    /// Records a good frame (ends a stall).
    pub fn frame(&mut self, now: Instant) {
        self.last = now;
        self.stalled = false;
    }

    /// `Some(time since last frame)` the first time the timeout is exceeded.
    pub fn poll(&mut self, now: Instant) -> Option<Duration> {
        let since = now.saturating_duration_since(self.last);
        if !self.stalled && since > self.timeout {
            self.stalled = true;
            return Some(since);
        }
        None
    }

    /// Whether a stall is in progress.
    pub fn is_stalled(&self) -> bool {
        self.stalled
    }
}

/// Anything that reads frames (OpenCV's `VideoCapture`, or a test double).
pub trait FrameSource {
    /// Reads the next frame into `into`; `false` when none is available.
    fn read_frame(&mut self, into: &mut Mat) -> Result<bool, CaptureError>;
    /// Whether the source ends (a file) rather than waits (a camera or stream).
    fn is_finite(&self) -> bool;
}

/// OpenCV `VideoCapture` as a [`FrameSource`].
pub struct VideoSource {
    cap: videoio::VideoCapture,
    finite: bool,
}

impl std::fmt::Debug for VideoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSource")
            .field("finite", &self.finite)
            .finish_non_exhaustive()
    }
}

impl FrameSource for VideoSource {
    fn read_frame(&mut self, into: &mut Mat) -> Result<bool, CaptureError> {
        Ok(self.cap.read(into)?)
    }
    fn is_finite(&self) -> bool {
        self.finite
    }
}

/// Describes a source for messages.
pub fn describe(source: &CaptureSource) -> String {
    match source {
        CaptureSource::Device(i) => format!("device {i}"),
        CaptureSource::File(p) => format!("file {}", p.display()),
        CaptureSource::Url(u) => format!("url {u}"),
    }
}

impl VideoSource {
    /// Opens a device, file or URL and requests the resolution and frame rate.
    pub fn open(
        source: &CaptureSource,
        resolution: [u32; 2],
        fps: f64,
    ) -> Result<Self, CaptureError> {
        let (cap, finite) = match source {
            CaptureSource::Device(i) => {
                let cap = videoio::VideoCapture::new(*i, videoio::CAP_ANY)?;
                if !cap.is_opened()? {
                    return Err(CaptureError::DeviceNotFound(*i));
                }
                (cap, false)
            }
            CaptureSource::File(p) => {
                let s = p.display().to_string();
                // Image sequences ("frame_%03d.png") are not a single existing file.
                if !s.contains('%') && !p.exists() {
                    return Err(CaptureError::FileNotFound(s));
                }
                let cap = videoio::VideoCapture::from_file(&s, videoio::CAP_ANY)?;
                if !cap.is_opened()? {
                    return Err(CaptureError::OpenFailed(s));
                }
                (cap, true)
            }
            CaptureSource::Url(u) => {
                let cap = videoio::VideoCapture::from_file(u, videoio::CAP_ANY)?;
                if !cap.is_opened()? {
                    return Err(CaptureError::OpenFailed(u.clone()));
                }
                (cap, false)
            }
        };
        let mut src = Self { cap, finite };
        if !finite {
            // Requests; a camera may pick the nearest mode it supports.
            src.cap
                .set(videoio::CAP_PROP_FRAME_WIDTH, resolution[0] as f64)?;
            src.cap
                .set(videoio::CAP_PROP_FRAME_HEIGHT, resolution[1] as f64)?;
            src.cap.set(videoio::CAP_PROP_FPS, fps)?;
        }
        Ok(src)
    }
}

/// A frame source with size checks, counters, timestamps and stall detection.
#[derive(Debug)]
pub struct Capture<S = VideoSource> {
    source: S,
    name: String,
    expected: (i32, i32),
    monitor: StallMonitor,
    stats: CaptureStats,
    pending: Option<(Mat, Instant, SystemTime)>,
    seq: u64,
    buf: Mat,
    ended: bool,
}

/// Classifies a frame: `None` when good.
pub fn check_frame(m: &Mat, expected: (i32, i32)) -> Option<SkipReason> {
    if m.empty() || m.depth() != core::CV_8U || !matches!(m.channels(), 1 | 3 | 4) {
        return Some(SkipReason::Corrupt);
    }
    if (m.cols(), m.rows()) != expected {
        return Some(SkipReason::WrongSize {
            width: m.cols(),
            height: m.rows(),
        });
    }
    None
}

impl Capture<VideoSource> {
    /// Opens the configured source; fails if it delivers no frame within 2 s (or the stall
    /// timeout, whichever is longer).
    pub fn from_config(cfg: &VisionConfig) -> Result<Self, CaptureError> {
        let src = VideoSource::open(&cfg.source, cfg.resolution, cfg.fps)?;
        let timeout = Duration::from_millis(cfg.stall_timeout_ms);
        let res = (cfg.resolution[0] as i32, cfg.resolution[1] as i32);
        Self::with_source(
            src,
            describe(&cfg.source),
            res,
            timeout,
            timeout.max(Duration::from_secs(2)),
        )
    }
}

impl<S: FrameSource> Capture<S> {
    /// Wraps a source; reads a probe frame (any size) within `probe` or fails.
    pub fn with_source(
        mut source: S,
        name: String,
        expected: (i32, i32),
        stall_timeout: Duration,
        probe: Duration,
    ) -> Result<Self, CaptureError> {
        let start = Instant::now();
        let mut m = Mat::default();
        loop {
            if source.read_frame(&mut m)? && !m.empty() {
                break;
            }
            if source.is_finite() || start.elapsed() > probe {
                return Err(CaptureError::NoFrames {
                    source_name: name,
                    timeout_ms: probe.as_millis() as u64,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let now = Instant::now();
        Ok(Self {
            source,
            name,
            expected,
            monitor: StallMonitor::new(stall_timeout, now),
            stats: CaptureStats::default(),
            pending: Some((m, now, SystemTime::now())),
            seq: 0,
            buf: Mat::default(),
            ended: false,
        })
    }

    /// Source description.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Counters.
    pub fn stats(&self) -> CaptureStats {
        self.stats
    }

    /// Next event. Blocks until a frame arrives, a file ends, or (for a live source whose read
    /// returns empty-handed) the stall timeout passes; a read that itself blocks longer is
    /// the caller's to watch with a [`StallMonitor`] from another thread.
    pub fn next_event(&mut self) -> Result<CaptureEvent, CaptureError> {
        let (img, at, ts) = match self.pending.take() {
            Some(p) => p,
            None => {
                if self.ended {
                    return Ok(CaptureEvent::EndOfStream);
                }
                let call_start = Instant::now();
                loop {
                    let ok = self.source.read_frame(&mut self.buf)?;
                    let now = Instant::now();
                    if ok {
                        break (std::mem::take(&mut self.buf), now, SystemTime::now());
                    }
                    if self.source.is_finite() {
                        self.ended = true;
                        return Ok(CaptureEvent::EndOfStream);
                    }
                    if let Some(since_last) = self.monitor.poll(now) {
                        self.stats.stalls += 1;
                        return Ok(CaptureEvent::Stalled { since_last });
                    }
                    if self.monitor.is_stalled() && now - call_start > self.monitor.timeout {
                        // Still stalled: repeat the report (not counted again).
                        return Ok(CaptureEvent::Stalled {
                            since_last: now - self.monitor.last,
                        });
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
        };
        if let Some(reason) = check_frame(&img, self.expected) {
            match reason {
                SkipReason::Corrupt => self.stats.corrupt += 1,
                SkipReason::WrongSize { .. } => self.stats.wrong_size += 1,
            }
            if let Some(since_last) = self.monitor.poll(at) {
                self.stats.stalls += 1;
                return Ok(CaptureEvent::Stalled { since_last });
            }
            return Ok(CaptureEvent::Skipped(reason));
        }
        self.monitor.frame(at);
        self.stats.frames += 1;
        let seq = self.seq;
        self.seq += 1;
        Ok(CaptureEvent::Frame(CameraFrame {
            image: img,
            seq,
            captured_at: at,
            timestamp: ts,
        }))
    }

    /// Next good frame, skipping bad ones; `None` at end of stream or on a stall.
    pub fn next_frame(&mut self) -> Result<Option<CameraFrame>, CaptureError> {
        loop {
            match self.next_event()? {
                CaptureEvent::Frame(f) => return Ok(Some(f)),
                CaptureEvent::Skipped(_) => continue,
                CaptureEvent::Stalled { .. } | CaptureEvent::EndOfStream => return Ok(None),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, CV_16UC1, CV_8UC3};
    use std::collections::VecDeque;

    /// Yields queued frames, then nothing (a live source that stopped).
    struct Fake(VecDeque<Mat>);
    impl FrameSource for Fake {
        fn read_frame(&mut self, into: &mut Mat) -> Result<bool, CaptureError> {
            match self.0.pop_front() {
                Some(m) => {
                    *into = m;
                    Ok(true)
                }
                None => Ok(false),
            }
        }
        fn is_finite(&self) -> bool {
            false
        }
    }

    fn img(w: i32, h: i32, t: i32) -> Mat {
        Mat::new_rows_cols_with_default(h, w, t, Scalar::all(0.0)).unwrap()
    }

    #[test]
    fn skips_wrong_size_and_corrupt_then_detects_stall() {
        let frames = [
            img(64, 48, CV_8UC3),
            img(32, 24, CV_8UC3),
            img(64, 48, CV_16UC1),
            Mat::default(),
            img(64, 48, CV_8UC3),
        ];
        let src = Fake(frames.into_iter().collect());
        let t = Duration::from_millis(60);
        let mut cap = Capture::with_source(src, "fake".into(), (64, 48), t, t).unwrap();
        let mut got = Vec::new();
        let start = Instant::now();
        loop {
            match cap.next_event().unwrap() {
                CaptureEvent::Frame(f) => got.push(f.seq),
                CaptureEvent::Skipped(_) => {}
                CaptureEvent::Stalled { since_last } => {
                    assert!(since_last >= t);
                    break;
                }
                CaptureEvent::EndOfStream => panic!("live source cannot end"),
            }
            assert!(start.elapsed() < Duration::from_secs(2));
        }
        assert_eq!(got, vec![0, 1]);
        let s = cap.stats();
        assert_eq!((s.frames, s.wrong_size, s.corrupt, s.stalls), (2, 1, 2, 1));
        assert!(start.elapsed() < Duration::from_millis(250));
    }

    #[test]
    fn stall_monitor_reports_once() {
        let t0 = Instant::now();
        let mut m = StallMonitor::new(Duration::from_millis(250), t0);
        assert_eq!(m.poll(t0 + Duration::from_millis(200)), None);
        assert!(m.poll(t0 + Duration::from_millis(260)).is_some());
        assert_eq!(m.poll(t0 + Duration::from_millis(300)), None);
        m.frame(t0 + Duration::from_millis(310));
        assert!(!m.is_stalled());
    }

    #[test]
    fn missing_sources_are_clear_errors() {
        let e = VideoSource::open(
            &CaptureSource::File("/nonexistent/arena.mp4".into()),
            [1600, 1200],
            20.0,
        )
        .unwrap_err();
        assert!(matches!(e, CaptureError::FileNotFound(_)), "{e}");
        assert!(e.to_string().contains("/nonexistent/arena.mp4"));
        let e = VideoSource::open(&CaptureSource::Device(97), [1600, 1200], 20.0).unwrap_err();
        assert!(matches!(e, CaptureError::DeviceNotFound(97)), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("garbage.avi");
        std::fs::write(&bad, b"not a video").unwrap();
        let e = VideoSource::open(&CaptureSource::File(bad), [1600, 1200], 20.0).unwrap_err();
        assert!(matches!(e, CaptureError::OpenFailed(_)), "{e}");
    }
}
