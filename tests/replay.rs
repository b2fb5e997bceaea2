//! Replay of recorded trials over real HTTP (`GET /api/v1/trials/{id}/replay`): frames from a
//! real station recording, downsampling, a recording cut mid-row, corrupt and missing files,
//! unknown ids.

#[path = "common/api.rs"]
mod api_common;

use api_common::Server;
use reqwest::Method;
use serde_json::{json, Value};

/// A short trial of 50 virtual agents, stopped after 30 ticks; its id.
async fn recorded(s: &Server) -> String {
    let id = s.start_small(&[]).await;
    s.wait_tick(30).await;
    let (code, v) = s
        .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
        .await;
    assert_eq!(code, 200, "{v}");
    id
}

async fn replay(s: &Server, id: &str, query: &str) -> (u16, Value) {
    let r = s.get(&format!("/trials/{id}/replay{query}")).await;
    let code = r.status().as_u16();
    (code, r.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn a_recorded_trial_replays_as_frames_with_its_series() {
    let s = Server::start().await;
    let id = recorded(&s).await;
    let (code, v) = replay(&s, &id, "").await;
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["id"], id.as_str());
    assert_eq!(v["complete"], true);
    assert_eq!(v["partial"], false);
    assert_eq!(v["stride"], 1);
    assert_eq!(v["tick_hz"], 20.0);
    let frames = v["frames"].as_array().unwrap();
    let n = v["frames_recorded"].as_u64().unwrap() as usize;
    assert!(n >= 30, "{n}");
    assert_eq!(frames.len(), n);
    let ticks: Vec<u64> = frames.iter().map(|f| f["tick"].as_u64().unwrap()).collect();
    assert!(ticks.windows(2).all(|w| w[0] < w[1]), "{ticks:?}");
    for f in frames {
        let agents = f["agents"].as_array().unwrap();
        assert_eq!(agents.len(), 50);
        // scenario units: the arena is [-pi, pi)^2 (agents may leave it a little)
        assert!(agents
            .iter()
            .all(|a| a[0].as_f64().unwrap().abs() < 2.0 * std::f64::consts::PI));
    }
    // the agents move, and each frame carries its tick's metrics
    assert_ne!(frames[0]["agents"], frames[n - 1]["agents"]);
    assert!(frames[n - 1]["metrics"]["ebar_pct"].as_f64().unwrap() > 0.0);
    let series = &v["series"];
    let t = series["t"].as_array().unwrap();
    assert!(t.len() >= n);
    assert_eq!(t.len(), series["ebar_pct"].as_array().unwrap().len());
    assert_eq!(t.len(), series["kl"].as_array().unwrap().len());

    // thinned on request: evenly spaced, the last frame kept
    let (code, w) = replay(&s, &id, "?max_frames=5").await;
    assert_eq!(code, 200, "{w}");
    let thin = w["frames"].as_array().unwrap();
    assert!(thin.len() <= 6 && thin.len() >= 3, "{}", thin.len());
    assert!(w["stride"].as_u64().unwrap() >= 8);
    assert_eq!(thin.last().unwrap()["tick"], frames[n - 1]["tick"]);

    // bad query, unknown id
    let (code, p) = replay(&s, &id, "?max_frames=0").await;
    assert_eq!(
        (code, p["field"].as_str()),
        (422, Some("max_frames")),
        "{p}"
    );
    let (code, p) = replay(&s, "no-such-trial", "").await;
    assert_eq!(code, 404, "{p}");
    assert_eq!(p["type"], "/problems/not-found");
}

#[tokio::test]
async fn cut_corrupt_and_missing_recordings() {
    let s = Server::start().await;
    let id = recorded(&s).await;
    let dir = s.data.path().join(&id);
    let (_, full) = replay(&s, &id, "").await;
    let n = full["frames_recorded"].as_u64().unwrap();

    // a process killed mid-write: the last row is half written
    let pos = std::fs::read(dir.join("positions.csv")).unwrap();
    std::fs::write(dir.join("positions.csv"), &pos[..pos.len() - 7]).unwrap();
    let (code, v) = replay(&s, &id, "").await;
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["partial"], true);
    assert_eq!(v["frames_recorded"].as_u64().unwrap(), n - 1);
    let last = v["frames"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(last["agents"].as_array().unwrap().len(), 50);

    // garbage in the middle is an error naming the file and line
    let text = String::from_utf8(pos.clone()).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[5] = "5,0.05,agent,4,not-a-number,0.1,";
    std::fs::write(dir.join("positions.csv"), lines.join("\n") + "\n").unwrap();
    let (code, p) = replay(&s, &id, "").await;
    assert_eq!(code, 422, "{p}");
    assert_eq!(p["field"], "id");
    let detail = p["detail"].as_str().unwrap();
    assert!(detail.contains("positions.csv line 6"), "{detail}");
    assert!(
        !detail.contains(s.data.path().to_str().unwrap()),
        "no paths: {detail}"
    );

    // no positions at all
    std::fs::remove_file(dir.join("positions.csv")).unwrap();
    let (code, p) = replay(&s, &id, "").await;
    assert_eq!(code, 422, "{p}");
    assert!(
        p["detail"].as_str().unwrap().contains("no positions.csv"),
        "{p}"
    );
}
