//! Graceful shutdown: a real SIGTERM during a real-time trial stops it within 2 s, the
//! recording is closed with `stop` and `interrupted` events (one test: signal handlers are
//! process-wide).

use std::time::{Duration, Instant};

use swarmlab::config::Config;
use swarmlab::station::shutdown::Shutdown;
use swarmlab::station::trial::TrialState;
use swarmlab::station::StationHandle;

#[test]
fn sigterm_stops_the_trial_and_records_the_interruption() {
    let cfg = Config::from_layers(
        None,
        &[
            "station.listen=\"127.0.0.1:0\"".into(),
            "grid.mesh=64".into(),
            "sim.duration=100.0".into(), // far longer than the test
            "output.plots=false".into(),
        ],
    )
    .unwrap();
    let st = StationHandle::start(cfg).unwrap();
    let sd = Shutdown::install_with(&st, None).unwrap();
    let pid = std::process::id().to_string();
    let sent = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1500));
        let t = Instant::now();
        let ok = std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -TERM");
        t
    });
    let dir = tempfile::tempdir().unwrap();
    let status = st.run_trial(Some(dir.path().join("t"))).unwrap();
    let stopped = Instant::now();
    st.shutdown();
    let signalled = sent.join().unwrap();
    assert!(sd.requested());
    assert!(
        stopped.duration_since(signalled) < Duration::from_secs(2),
        "trial stopped {:?} after the signal",
        stopped.duration_since(signalled)
    );
    assert_eq!(status.state, TrialState::Stopped, "{:?}", status.error);
    assert!(
        status.tick > 0 && status.tick < 2000,
        "tick {}",
        status.tick
    );
    assert!(sd.record(&status).unwrap());
    let events = std::fs::read_to_string(dir.path().join("t/events.jsonl")).unwrap();
    let kinds: Vec<String> = events
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["event"].to_string())
        .collect();
    assert!(kinds.iter().any(|k| k == "\"stop\""), "{kinds:?}");
    assert_eq!(
        kinds.last().map(String::as_str),
        Some("\"interrupted\""),
        "{kinds:?}"
    );
    assert!(events.contains("SIGTERM"));
}
