//! `summary.json` has the same keys for the three ways a trial runs: headless `trial run`,
//! the station's `trial run --robots K` (lockstep, simulated robots over loopback TCP), and a
//! trial started through the operator API of `serve`.

#[path = "common/api.rs"]
mod api_common;
mod common;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use swarmlab::headless::{run_headless, HeadlessOptions};
use swarmlab::station::trial::Lifecycle;
use swarmlab::station::StationHandle;

fn keys(v: &serde_json::Value) -> BTreeSet<String> {
    v.as_object()
        .unwrap_or_else(|| panic!("not an object: {v}"))
        .keys()
        .cloned()
        .collect()
}

const COMMON: [&str; 8] = [
    "final_ebar_pct",
    "min_ebar_pct",
    "final_kl",
    "max_kl",
    "ticks",
    "sim_time",
    "wall_time_s",
    "tick_compute_us",
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn summary_keys_are_the_same_for_headless_station_and_serve() {
    let dir = tempfile::tempdir().unwrap();

    // headless `trial run`
    let cfg = swarmlab::config::Config::from_layers(
        None,
        &[
            "grid.mesh=32".into(),
            "sim.duration=0.2".into(),
            "output.plots=false".into(),
        ],
    )
    .unwrap();
    let out = dir.path().join("headless");
    run_headless(&cfg, &out, HeadlessOptions::default()).unwrap();
    let headless = common::read_json(&out.join("summary.json"));

    // `trial run --robots K`
    let out = dir.path().join("station");
    let o2 = out.clone();
    let st = tokio::task::spawn_blocking(move || {
        let st = StationHandle::start(common::lockstep(20, &[])).unwrap();
        let s = st.run_trial(Some(o2)).unwrap();
        st.shutdown();
        s
    })
    .await
    .unwrap();
    assert_eq!(st.state, Lifecycle::Completed, "{:?}", st.error);
    let station = common::read_json(&out.join("summary.json"));

    // `serve`: a short trial through the API, to its end
    let s = api_common::Server::start().await;
    let id = s
        .start_small(&["sim.duration=0.3", "output.plots=false"])
        .await;
    let t0 = Instant::now();
    let served = loop {
        let v: serde_json::Value = s.get(&format!("/trials/{id}")).await.json().await.unwrap();
        if !v["summary"].is_null() {
            break v["summary"].clone();
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no summary: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };

    for (what, v) in [
        ("headless", &headless),
        ("station", &station),
        ("serve", &served),
    ] {
        for k in COMMON {
            assert!(!v[k].is_null(), "{what}: {k} missing in {v}");
        }
        assert!(
            v["tick_compute_us"]["p99"].as_f64().unwrap() > 0.0,
            "{what}: {v}"
        );
    }
    assert_eq!(
        keys(&headless),
        keys(&station),
        "headless vs trial run --robots"
    );
    assert_eq!(keys(&station), keys(&served), "trial run --robots vs serve");
    assert_eq!(station["ticks"], 20);
    assert_eq!(station["reason"], "completed");
    assert_eq!(served["reason"], "completed", "{served}");
    assert!(
        headless["state"].is_null(),
        "no station fields headless: {headless}"
    );
    assert_eq!(station["state"], "completed");
}
