//! Motor calibration over real loopback TCP: a station with one in-process simulated robot
//! whose servos have a known true trim and gain runs the routine through the simulated camera
//! (default noise: 2 mm, 0.01 rad); the fit recovers the truth, the robot stores it, the
//! measurements are saved, and the routine is refused during a trial and for unknown robots.

mod common;

use std::time::{Duration, Instant};

use swarmlab::station::calibration::{CalibrateMotors, CalibrationError, CalibrationPlan};
use swarmlab::station::trial::{BeginTrial, GetStatus, StopTrial};
use swarmlab::station::StationHandle;

const TRUE_TRIM: [f64; 2] = [22.0, -15.0];
const TRUE_GAIN: [f64; 2] = [1.15, 0.88];

fn wait_connected(st: &StationHandle) {
    let t0 = Instant::now();
    while !st
        .call(GetStatus)
        .unwrap()
        .robots
        .iter()
        .all(|r| r.connected)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "robot never connected"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn calibration_recovers_the_true_servo_trim_and_gain() {
    let data = tempfile::tempdir().unwrap();
    let cfg = common::realtime(&[
        "robots.ids=[1]",
        "robots.initial=[[0.0, 0.0, 0.0]]",
        &format!("robots.sim_trim_us=[[{}, {}]]", TRUE_TRIM[0], TRUE_TRIM[1]),
        &format!("robots.sim_gain=[[{}, {}]]", TRUE_GAIN[0], TRUE_GAIN[1]),
        &format!("station.data_root={:?}", data.path().to_str().unwrap()),
    ]);
    let st = StationHandle::start(cfg).unwrap();
    wait_connected(&st);
    let plan = CalibrationPlan {
        pulses_us: vec![1300, 1400, 1450, 1550, 1600, 1700],
        duration_ms: 1000,
        settle_ms: 150,
        store: true,
    };
    let unknown = st
        .call(CalibrateMotors {
            robot_id: 9,
            plan: plan.clone(),
        })
        .unwrap();
    assert_eq!(unknown.unwrap_err(), CalibrationError::UnknownRobot(9));
    let r = st
        .call(CalibrateMotors {
            robot_id: 1,
            plan: plan.clone(),
        })
        .unwrap()
        .unwrap_or_else(|e| panic!("calibration failed: {e}"));
    // tolerance: 5 us of trim, 5 % of gain (the camera noise gives about 1-2 us and 1-2 %)
    for (i, w) in [&r.fit.left, &r.fit.right].into_iter().enumerate() {
        assert!(
            (w.trim_us - TRUE_TRIM[i]).abs() < 5.0,
            "wheel {i}: trim {} vs {} ({w:?})",
            w.trim_us,
            TRUE_TRIM[i]
        );
        assert!(
            (w.gain - TRUE_GAIN[i]).abs() < 0.05 * TRUE_GAIN[i],
            "wheel {i}: gain {} vs {} ({w:?})",
            w.gain,
            TRUE_GAIN[i]
        );
        assert_eq!(w.spins, 6);
        assert!(w.residual_rms_rad_s < 0.3, "{w:?}");
    }
    let stored = r.stored.expect("stored");
    assert!(stored.ok);
    assert!((f64::from(stored.left[0]) - r.fit.left.trim_us).abs() < 1e-3);
    assert!((f64::from(stored.right[1]) - r.fit.right.gain).abs() < 1e-5);
    // the saved measurements
    assert!(r.file.starts_with(data.path().join("calibration")));
    let saved = common::read_json(&r.file);
    assert_eq!(saved["robot_id"], 1);
    assert_eq!(saved["spins"].as_array().unwrap().len(), 12);
    assert!(
        saved["fit"]["left"]["residuals_rad_s"]
            .as_array()
            .unwrap()
            .len()
            == 6
    );
    assert!(saved["track"].as_array().unwrap().len() > 100);

    // no calibration while a trial starts or runs, and no trial while ... (checked in unit code)
    st.call(BeginTrial {
        out_dir: Some(data.path().join("trial")),
    })
    .unwrap()
    .unwrap();
    let during = st.call(CalibrateMotors { robot_id: 1, plan }).unwrap();
    assert!(
        matches!(during, Err(CalibrationError::TrialRunning(_))),
        "{during:?}"
    );
    st.call(StopTrial::live("test")).unwrap().unwrap();
    st.shutdown();
}

#[path = "common/api.rs"]
mod api_common;

/// The HTTP entry point: problem JSON for an unknown robot (404), a bad plan (422, naming the
/// field) and a running trial (409); a short calibration runs as a job (202) whose result has
/// the fit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibrate_endpoint_answers_with_the_fit_and_refuses_during_a_trial() {
    use reqwest::Method;
    use serde_json::json;
    let s = api_common::Server::start_with(
        1,
        swarmlab::api::ApiOptions::default(),
        &["robots.sim_trim_us=[[10, -10]]"],
    )
    .await;
    let (code, v) = s.json(Method::POST, "/robots/9/calibrate", json!({})).await;
    assert_eq!(code, 404, "{v}");
    let (code, v) = s
        .json(
            Method::POST,
            "/robots/1/calibrate",
            json!({"duration_ms": 0}),
        )
        .await;
    assert_eq!(code, 422, "{v}");
    assert_eq!(v["field"], "duration_ms", "{v}");
    let (code, v) = s
        .json(Method::POST, "/robots/1/calibrate", json!({"pulse": 1}))
        .await;
    assert_eq!(code, 422, "{v}");
    let t0 = Instant::now();
    while s
        .get("/robots")
        .await
        .json::<serde_json::Value>()
        .await
        .unwrap()[0]["connected"]
        != true
    {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "robot never connected"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let plan = json!({"pulses_us": [1300, 1450, 1550, 1700], "duration_ms": 700, "settle_ms": 100});
    let (code, job) = s
        .json(Method::POST, "/robots/1/calibrate", plan.clone())
        .await;
    assert_eq!(code, 202, "{job}");
    assert_eq!(job["state"], "running");
    assert!(job["expected_s"].as_f64().unwrap() > 6.0, "{job}");
    // a second one while it runs is a conflict
    let (code, v) = s
        .json(Method::POST, "/robots/1/calibrate", plan.clone())
        .await;
    assert_eq!(code, 409, "{v}");
    let url = format!("/jobs/{}", job["job"].as_str().unwrap());
    let t0 = Instant::now();
    let mut progress = 0.0;
    let v = loop {
        let j: serde_json::Value = s.get(&url).await.json().await.unwrap();
        let p = j["progress"].as_f64().unwrap();
        assert!(p >= progress && p <= 1.0, "{j}");
        progress = p;
        if j["state"] != "running" {
            assert_eq!(j["state"], "done", "{j}");
            assert_eq!(p, 1.0);
            break j["result"].clone();
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{j}");
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    assert!(
        (v["fit"]["left"]["trim_us"].as_f64().unwrap() - 10.0).abs() < 8.0,
        "{v}"
    );
    assert!(
        (v["fit"]["right"]["trim_us"].as_f64().unwrap() + 10.0).abs() < 8.0,
        "{v}"
    );
    assert_eq!(v["stored"]["ok"], true);
    // the file is named under the data root, not by the server's absolute path
    let file = v["file"].as_str().unwrap();
    assert!(file.starts_with("calibration/"), "{file}");
    assert!(s.data.path().join(file).exists());
    let list: serde_json::Value = s.get("/jobs").await.json().await.unwrap();
    assert_eq!(list[0]["job"], job["job"]);
    let _id = s.start_small(&[]).await;
    let (code, v) = s.json(Method::POST, "/robots/1/calibrate", plan).await;
    assert_eq!(code, 409, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("trial"), "{v}");
}
