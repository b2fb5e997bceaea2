//! `GET /metrics`: the Prometheus text exposition of the station's registry (counters and
//! tick histograms, written lock-free by the control path) plus gauges read from the
//! station's status at scrape time (trial, robots connected, round-trip times, clients).

use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::routes::AppState;
use crate::obs::exposition::{Exposition, CONTENT_TYPE};

/// `GET /metrics`.
pub async fn metrics(State(s): State<AppState>) -> Response {
    let st = s.station.status().await;
    let mut e = Exposition::new();
    s.metrics.write(&mut e);
    let running = st.state == "running";
    e.gauge(
        "swarmlab_trial_running",
        "1 while a trial is starting or running.",
        f64::from(u8::from(running)),
    );
    e.gauge(
        "swarmlab_trial_tick",
        "Tick of the current (or last) trial.",
        st.tick as f64,
    );
    e.gauge(
        "swarmlab_trial_overruns",
        "Overruns (missed ticks) in the current trial.",
        st.overruns as f64,
    );
    e.gauge(
        "swarmlab_tick_rate_hz",
        "Measured control-loop rate.",
        st.tick_rate_hz,
    );
    e.gauge(
        "swarmlab_tick_target_hz",
        "Nominal control-loop rate.",
        st.target_rate_hz,
    );
    let count = |f: &dyn Fn(&super::handle::RobotInfo) -> bool| {
        st.robots.iter().filter(|r| f(r)).count() as f64
    };
    e.gauge(
        "swarmlab_robots_configured",
        "Robots the station expects.",
        st.robots.len() as f64,
    );
    e.gauge(
        "swarmlab_robots_connected",
        "Robots with a live link.",
        count(&|r| r.connected),
    );
    e.gauge(
        "swarmlab_robots_tracked",
        "Robots the camera currently sees.",
        count(&|r| r.found),
    );
    let rtt: Vec<(Vec<(&str, &str)>, f64)> = st
        .robots
        .iter()
        .filter_map(|r| Some((vec![("robot", r.id.as_str())], r.rtt_ms? / 1000.0)))
        .collect();
    e.gauge_family(
        "swarmlab_robot_rtt_seconds",
        "Last ping round-trip time per robot.",
        &rtt,
    );
    e.gauge(
        "swarmlab_ws_clients",
        "Connected WebSocket clients.",
        s.clients.load(Ordering::Relaxed) as f64,
    );
    ([(header::CONTENT_TYPE, CONTENT_TYPE)], e.finish()).into_response()
}
