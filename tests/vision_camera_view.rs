//! The annotated camera view over real HTTP (feature `vision`): a station on the synthetic
//! camera serves the newest annotated frame as a JPEG of the configured width, new frames
//! keep coming, the arena outline is drawn in its colour, and the MJPEG stream carries them.
#![cfg(feature = "vision")]

#[path = "common/api.rs"]
mod api_common;

use std::time::{Duration, Instant};

use api_common::Server;
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use serde_json::Value;

/// The newest frame once there is one: (sequence number, JPEG bytes).
async fn frame(s: &Server, after: u64) -> (u64, Vec<u8>) {
    let t0 = Instant::now();
    loop {
        let r = s.get("/camera/frame.jpg").await;
        if r.status().as_u16() == 200 {
            assert_eq!(r.headers()["content-type"], "image/jpeg");
            assert_eq!(r.headers()["cache-control"], "no-store");
            let seq: u64 = r.headers()["x-frame-seq"]
                .to_str()
                .unwrap()
                .parse()
                .unwrap();
            if seq > after {
                return (seq, r.bytes().await.unwrap().to_vec());
            }
        } else {
            assert_eq!(r.status().as_u16(), 503, "before the first frame");
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no camera frame");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn decode(jpeg: &[u8]) -> Mat {
    let buf = Vector::<u8>::from_slice(jpeg);
    let img = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR).unwrap();
    assert!(!img.empty(), "decodable JPEG");
    img
}

/// Pixels close to the outline colour (BGR 255, 200, 0).
fn outline_pixels(img: &Mat) -> usize {
    let mut n = 0;
    for y in 0..img.rows() {
        for x in 0..img.cols() {
            let p = img.at_2d::<opencv::core::Vec3b>(y, x).unwrap();
            if p[0] > 170 && (120..=240).contains(&p[1]) && p[2] < 110 {
                n += 1;
            }
        }
    }
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn synthetic_camera_serves_annotated_jpeg_frames_and_mjpeg() {
    let s = Server::start_with(
        2,
        swarmlab::api::ApiOptions::default(),
        &[
            "camera.source=\"synthetic\"",
            "camera.synthetic_resolution=[1600,1200]",
            "camera.view_width=400",
            "camera.view_fps=10",
        ],
    )
    .await;
    let st: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(st["camera"]["view"], true, "{st}");
    assert_eq!(st["camera"]["view_width"], 400);
    s.start_small(&[]).await;

    let (seq1, a) = frame(&s, 0).await;
    let img = decode(&a);
    assert_eq!((img.cols(), img.rows()), (400, 300));
    assert!(outline_pixels(&img) > 200, "the arena outline is drawn");
    let (seq2, b) = frame(&s, seq1).await;
    assert!(seq2 > seq1);
    assert_ne!(a, b, "a later frame differs (sensor noise, moving robots)");

    // the MJPEG stream: a multipart body of JPEG parts
    let r = s.get("/camera/stream").await;
    assert_eq!(r.status().as_u16(), 200);
    let ctype = r.headers()["content-type"].to_str().unwrap().to_string();
    assert!(
        ctype.starts_with("multipart/x-mixed-replace; boundary="),
        "{ctype}"
    );
    let boundary = format!("--{}", ctype.split("boundary=").nth(1).unwrap());
    let mut r = r;
    let mut got = Vec::new();
    let t0 = Instant::now();
    while count(&got, boundary.as_bytes()) < 3 {
        let chunk = tokio::time::timeout(Duration::from_secs(30), r.chunk())
            .await
            .expect("stream keeps sending")
            .unwrap()
            .expect("stream open");
        got.extend_from_slice(&chunk);
        assert!(t0.elapsed() < Duration::from_secs(60));
    }
    // the first complete part decodes to the same size
    let text_end = find(&got, b"\r\n\r\n").unwrap() + 4;
    let head = String::from_utf8_lossy(&got[..text_end]).to_string();
    let len: usize = head
        .lines()
        .find_map(|l| l.strip_prefix("Content-Length: "))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let part = decode(&got[text_end..text_end + len]);
    assert_eq!((part.cols(), part.rows()), (400, 300));
    let st: Value = s.get("/status").await.json().await.unwrap();
    assert!(st["camera"]["frames"].as_u64().unwrap() >= 3, "{st}");
}

fn find(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

fn count(h: &[u8], n: &[u8]) -> usize {
    h.windows(n.len()).filter(|w| *w == n).count()
}
