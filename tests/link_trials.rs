//! Drive epochs over real TCP: three trials back to back in one station process; every robot
//! takes a drive and turns its wheels within 3 ticks of each trial's start (the link raises the
//! drive epoch when the next trial starts its sequence numbers over; without it the robots
//! ignored every command of the second trial as stale).

mod common;

use std::time::{Duration, Instant};

use swarmlab::api::StationError;
use swarmlab::station::trial::api::PrepareTrial;
use swarmlab::station::trial::{BeginTrial, GetStatus, Lifecycle, StopTrial};
use swarmlab::station::StationHandle;

#[test]
fn three_trials_back_to_back_drive_every_robot_from_their_first_ticks() {
    let data = tempfile::tempdir().unwrap();
    let st = StationHandle::start(common::realtime(&[])).unwrap();
    let ids: Vec<u16> = st.robots.keys().copied().collect();
    assert!(ids.len() >= 2);
    let t0 = Instant::now();
    while st
        .call(GetStatus)
        .unwrap()
        .robots
        .iter()
        .any(|r| !r.connected)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "robots did not connect"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    for trial in 0..3 {
        // what `serve` does for every trial after the first: prepare, then start
        if trial > 0 {
            let t = Instant::now();
            loop {
                let prep = PrepareTrial {
                    id: format!("trial-{trial}"),
                    cfg: Box::new(st.cfg.clone()),
                };
                match st.call(prep).unwrap() {
                    Err(StationError::Unavailable(_)) if t.elapsed() < Duration::from_secs(5) => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    r => break r.unwrap(),
                }
            }
        }
        st.call(BeginTrial {
            out_dir: Some(data.path().join(format!("trial-{trial}"))),
        })
        .unwrap()
        .unwrap();
        let started = Instant::now();
        // first tick of the trial at which each robot accepted a new drive and turned its wheels
        let mut moved_at = vec![None; ids.len()];
        let mut drive_at = vec![None; ids.len()];
        let mut first_tick = None;
        while moved_at.iter().any(Option::is_none) {
            let s = st.call(GetStatus).unwrap();
            assert!(
                started.elapsed() < Duration::from_secs(5),
                "trial {trial}: robots {:?} never moved (state {:?}, tick {})",
                ids.iter()
                    .zip(&moved_at)
                    .filter(|(_, m)| m.is_none())
                    .map(|(i, _)| *i)
                    .collect::<Vec<_>>(),
                s.state,
                s.tick
            );
            if s.state != Lifecycle::Running {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
            let first = *first_tick.get_or_insert(s.tick);
            for (i, id) in ids.iter().enumerate() {
                let p = st.robots[id].probe();
                let fresh = p.last_drive.is_some_and(|t| t > started);
                if drive_at[i].is_none() && fresh {
                    drive_at[i] = Some(s.tick.saturating_sub(first));
                }
                if moved_at[i].is_none() && fresh && !p.stopped() {
                    moved_at[i] = Some(s.tick.saturating_sub(first));
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let s = st.call(GetStatus).unwrap();
        eprintln!(
            "trial {trial}: first accepted drive {drive_at:?}, wheels moving {moved_at:?} (tick {}, safety stops {}, clamps {})",
            s.tick, s.safety_stops, s.safety_clamps
        );
        for ((id, d), m) in ids.iter().zip(&drive_at).zip(&moved_at) {
            let (d, m) = (d.unwrap(), m.unwrap());
            assert!(
                d <= 3,
                "trial {trial}: robot {id} took a drive only {d} ticks after the start"
            );
            // wheels turn with that drive unless the trial's safety layer held the robots
            // (a controller matter, reported in the status), which the link cannot change
            if s.safety_stops == 0 {
                assert!(
                    m <= 3,
                    "trial {trial}: robot {id} moved only {m} ticks after the start"
                );
            }
        }
        st.call(StopTrial::live("test")).unwrap().unwrap();
        let t = Instant::now();
        while st.call(GetStatus).unwrap().state == Lifecycle::Running {
            assert!(
                t.elapsed() < Duration::from_secs(5),
                "trial {trial} did not stop"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    st.shutdown();
}
