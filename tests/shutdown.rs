//! Graceful shutdown through `station::shutdown` (the path `serve` takes): a real SIGTERM
//! during a real-time trial interrupts it within 2 s, every robot is commanded to stop, the
//! recording is closed with `interrupted` and `stop` events and a summary (one test: signal
//! handlers are process-wide).

mod common;

use std::time::{Duration, Instant};

use swarmlab::station::shutdown::{on_signals, Shutdown, EXIT_WITHIN};
use swarmlab::station::trial::{BeginTrial, GetStatus, Lifecycle};
use swarmlab::station::StationHandle;
use swarmlab_protocol::RobotState;

#[test]
fn sigterm_interrupts_the_trial_stops_the_robots_and_closes_the_recording() {
    let st = StationHandle::start(common::realtime(&[])).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (signalled, stopped, status) = rt.block_on(async {
        let sd = Shutdown::new();
        on_signals(sd.trigger()).unwrap();
        let interrupted = sd.interrupt_trial(st.trial.clone());
        st.trial
            .send(BeginTrial {
                out_dir: Some(out.clone()),
            })
            .await
            .unwrap()
            .unwrap();
        let t0 = Instant::now();
        loop {
            let s = st.trial.send(GetStatus).await.unwrap();
            if s.state == Lifecycle::Running && s.tick > 20 {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "not running: {s:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let signalled = Instant::now();
        let pid = std::process::id().to_string();
        let kill = std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap();
        assert!(kill.success());
        assert_eq!(sd.triggered().await, "SIGTERM");
        sd.complete(EXIT_WITHIN).await.unwrap();
        let stopped = Instant::now();
        let status = interrupted.await.unwrap().unwrap();
        (signalled, stopped, status)
    });
    assert!(
        stopped.duration_since(signalled) < EXIT_WITHIN,
        "shut down {:?} after the signal",
        stopped.duration_since(signalled)
    );
    assert_eq!(status.state, Lifecycle::Interrupted, "{:?}", status.error);
    assert_eq!(status.interrupted.as_deref(), Some("SIGTERM"));
    // every robot got `stop` from the station (its own state says so; not its watchdog)
    let t0 = Instant::now();
    while !st
        .robots
        .values()
        .all(|r| r.probe().state == RobotState::Stopped && r.probe().stopped())
    {
        assert!(
            t0.elapsed() < Duration::from_millis(500),
            "robots not stopped: {:?}",
            st.robots.values().map(|r| r.probe()).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    st.shutdown();
    let events = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
    let kinds: Vec<String> = events
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["event"].to_string())
        .collect();
    let n = kinds.len();
    assert!(n >= 3, "{kinds:?}");
    assert_eq!(kinds[n - 2..], ["\"interrupted\"", "\"stop\""], "{kinds:?}");
    assert!(events.contains("SIGTERM"));
    let summary = common::read_json(&out.join("summary.json"));
    assert_eq!(summary["reason"], "interrupted");
    assert_eq!(summary["interrupted"], "SIGTERM");
    assert_eq!(summary["state"], "interrupted");
    let c = swarmlab::recording::check(&out).unwrap();
    assert!(c.contiguous() && c.torn.is_empty(), "{c:?}");
}
