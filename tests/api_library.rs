//! The operator's library over real HTTP on a random loopback port: scenarios (built-in,
//! uploaded, viewed, deleted) and recordings (annotated, zipped, compared, deleted).

#[path = "common/api.rs"]
mod api_common;

use api_common::Server;
use reqwest::Method;
use serde_json::{json, Value};

#[tokio::test]
async fn scenarios_are_built_in_uploaded_viewed_and_deleted() {
    // started outside the repository: the directory does not exist
    let s = Server::start_full(0, Default::default(), &[], "/nonexistent/scenarios".into()).await;
    let list: Value = s.get("/scenarios").await.json().await.unwrap();
    let names: Vec<(&str, &str)> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["name"].as_str().unwrap(), e["source"].as_str().unwrap()))
        .collect();
    assert_eq!(names.len(), 4, "{list}");
    assert!(names.iter().all(|(_, src)| *src == "builtin"), "{list}");
    let v: Value = s
        .get("/scenarios/multimodal-tracking")
        .await
        .json()
        .await
        .unwrap();
    assert!(v["toml"].as_str().unwrap().contains("orbit"), "{v}");
    assert_eq!(
        v["config"]["desired"]["modes"][0]["kappa"],
        json!([2.2, 2.2])
    );
    assert!(v["config"].get("station").is_none());
    assert_eq!(s.get("/scenarios/nope").await.status().as_u16(), 404);

    let text = "# a small one\nname = \"small\"\n[grid]\nmesh = 64\n[agents]\ncount = 40\n[sim]\nduration = 1000.0\n";
    let (code, v) = s
        .json(
            Method::POST,
            "/scenarios",
            json!({ "name": "small", "toml": text }),
        )
        .await;
    assert_eq!(code, 201, "{v}");
    assert_eq!(
        (v["source"].as_str(), v["agents"].as_u64()),
        (Some("uploaded"), Some(40))
    );
    assert_eq!(v["description"], "a small one");
    assert!(s.data.path().join("scenarios/small.toml").is_file());
    let (code, v) = s
        .json(
            Method::POST,
            "/scenarios",
            json!({ "name": "small-json", "scenario": { "grid": { "mesh": 64 }, "agents": { "count": 30 } } }),
        )
        .await;
    assert_eq!(code, 201, "{v}");
    for (body, code, field) in [
        (json!({ "name": "small", "toml": text }), 409, None),
        (
            json!({ "name": "monomodal-tracking", "toml": text }),
            409,
            None,
        ),
        (
            json!({ "name": "bad", "toml": "[grid]\nmesh = 7\n" }),
            422,
            Some("grid.mesh"),
        ),
        (
            json!({ "name": "bad", "toml": "[station]\ntick_hz = 5.0\n" }),
            422,
            Some("station"),
        ),
        (json!({ "name": "bad", "toml": "grid = [" }), 422, None),
        (json!({ "name": "../x", "toml": text }), 422, Some("name")),
    ] {
        let (c, p) = s.json(Method::POST, "/scenarios", body.clone()).await;
        assert_eq!(c, code, "{body} -> {p}");
        if let Some(f) = field {
            assert_eq!(p["field"], f, "{body} -> {p}");
        }
    }
    let list: Value = s.get("/scenarios").await.json().await.unwrap();
    assert_eq!(list.as_array().unwrap().len(), 6);
    // an uploaded scenario runs like a preset
    let r = s.post("/trials", json!({ "scenario": "small" })).await;
    assert_eq!(r.status().as_u16(), 201, "{}", r.text().await.unwrap());
    s.wait_tick(2).await;
    assert_eq!(s.status().await["state"], "running");
    let r = s
        .client
        .delete(s.url("/scenarios/small"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let r = s
        .client
        .delete(s.url("/scenarios/monomodal-tracking"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 409);
    let r = s
        .client
        .delete(s.url("/scenarios/small"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 404);
}

#[tokio::test]
async fn recordings_are_annotated_zipped_compared_and_deleted() {
    let s = Server::start().await;
    let mut ids = Vec::new();
    for kp in ["control.kp=5", "control.kp=40"] {
        let id = s.start_small(&[kp]).await;
        s.wait_tick(15).await;
        let (code, _) = s
            .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
            .await;
        assert_eq!(code, 200);
        ids.push(id);
    }
    let (a, b) = (&ids[0], &ids[1]);
    let (code, v) = s
        .json(
            Method::PUT,
            &format!("/trials/{a}/annotation"),
            json!({ "note": "slow gain", "tags": ["kp-sweep", "low"] }),
        )
        .await;
    assert_eq!(code, 200, "{v}");
    let list: Value = s.get("/trials").await.json().await.unwrap();
    let entry = list
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["id"] == a.as_str())
        .unwrap();
    assert_eq!(entry["note"], "slow gain");
    assert_eq!(entry["tags"], json!(["kp-sweep", "low"]));
    assert_eq!(entry["state"], "stopped");
    let (code, p) = s
        .json(
            Method::PUT,
            &format!("/trials/{a}/annotation"),
            json!({ "tags": [""] }),
        )
        .await;
    assert_eq!((code, p["field"].as_str()), (422, Some("tags[0]")), "{p}");
    let (code, _) = s
        .json(
            Method::PUT,
            "/trials/nope/annotation",
            json!({ "note": "x" }),
        )
        .await;
    assert_eq!(code, 404);

    let r = s.get(&format!("/trials/{a}/archive.zip")).await;
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "application/zip");
    let bytes = r.bytes().await.unwrap();
    let mut z = zip::ZipArchive::new(std::io::Cursor::new(bytes.to_vec())).unwrap();
    let names: Vec<String> = (0..z.len())
        .map(|i| z.by_index(i).unwrap().name().to_string())
        .collect();
    for f in [
        "metrics.csv",
        "summary.json",
        "events.jsonl",
        "config.toml",
        "annotation.json",
    ] {
        assert!(names.contains(&format!("{a}/{f}")), "{f} in {names:?}");
    }
    let mut metrics = String::new();
    std::io::Read::read_to_string(
        &mut z.by_name(&format!("{a}/metrics.csv")).unwrap(),
        &mut metrics,
    )
    .unwrap();
    assert_eq!(
        metrics,
        std::fs::read_to_string(s.data.path().join(a).join("metrics.csv")).unwrap()
    );

    let c: Value = s
        .get(&format!("/compare?ids={a},{b}"))
        .await
        .json()
        .await
        .unwrap();
    let t = c["trials"].as_array().unwrap();
    assert_eq!(t.len(), 2, "{c}");
    assert_eq!(
        (t[0]["id"].as_str(), t[1]["id"].as_str()),
        (Some(a.as_str()), Some(b.as_str()))
    );
    assert_eq!(t[0]["summary"]["kp"], 5.0);
    assert_eq!(t[1]["summary"]["kp"], 40.0);
    for e in t {
        let n = e["series"]["t"].as_array().unwrap().len();
        assert!(n >= 15, "{e}");
        assert_eq!(e["series"]["ebar_pct"].as_array().unwrap().len(), n);
        assert_eq!(e["series"]["kl"].as_array().unwrap().len(), n);
        assert!(e["summary"]["ticks"].as_u64().unwrap() >= 15);
        assert_eq!(
            e["summary"]["final_ebar_pct"],
            *e["series"]["ebar_pct"].as_array().unwrap().last().unwrap()
        );
    }
    assert_eq!(s.get("/compare?ids=nope").await.status().as_u16(), 404);
    assert_eq!(s.get("/compare").await.status().as_u16(), 422);

    let r = s
        .client
        .delete(s.url(&format!("/trials/{a}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    assert!(!s.data.path().join(a).exists());
    assert_eq!(s.get(&format!("/trials/{a}")).await.status().as_u16(), 404);
    // a running trial is not deleted
    let c = s.start_small(&[]).await;
    let r = s
        .client
        .delete(s.url(&format!("/trials/{c}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 409);
}

/// A Parquet recording through the API: the file list and single files, the zip, the replay
/// and the comparison, from the same files the station wrote.
#[tokio::test]
async fn parquet_recordings_are_downloaded_zipped_replayed_and_compared() {
    let options = swarmlab::api::ApiOptions::default();
    let s = Server::start_with(0, options, &["recording.format=\"parquet\""]).await;
    let id = s.start_small(&[]).await;
    s.wait_tick(15).await;
    let (code, _) = s
        .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
        .await;
    assert_eq!(code, 200);
    let dir = s.data.path().join(&id);
    // the recorder finishes its tables (the final footers) once the trial has ended
    let local = tempfile::tempdir().unwrap();
    let t0 = std::time::Instant::now();
    let table = loop {
        let r = s.get(&format!("/trials/{id}/files/metrics.parquet")).await;
        assert_eq!(r.status().as_u16(), 200);
        assert_eq!(
            r.headers()["content-type"],
            "application/vnd.apache.parquet"
        );
        let bytes = r.bytes().await.unwrap();
        assert!(bytes.starts_with(b"PAR1") && bytes.ends_with(b"PAR1"));
        std::fs::write(local.path().join("metrics.parquet"), &bytes).unwrap();
        let t = swarmlab::recording::read_table(local.path(), "metrics")
            .unwrap()
            .unwrap();
        if t.rows >= 15 || t0.elapsed() > std::time::Duration::from_secs(20) {
            break t;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    };
    let on_disk = swarmlab::recording::read_table(&dir, "metrics")
        .unwrap()
        .unwrap();
    assert_eq!(format!("{table:?}"), format!("{on_disk:?}"));
    assert!(table.rows >= 15, "{} rows", table.rows);
    let detail: Value = s.get(&format!("/trials/{id}")).await.json().await.unwrap();
    let files = detail.to_string();
    for f in [
        "metrics.parquet",
        "positions.parquet",
        "commands.parquet",
        "timings.parquet",
    ] {
        assert!(files.contains(f), "{f} not listed: {detail}");
    }
    assert!(!dir.join("metrics.csv").exists());
    let r = s.get(&format!("/trials/{id}/files/metrics.csv")).await;
    assert_eq!(r.status().as_u16(), 404);

    let r = s.get(&format!("/trials/{id}/archive.zip")).await;
    assert_eq!(r.status().as_u16(), 200);
    let bytes = r.bytes().await.unwrap();
    let mut z = zip::ZipArchive::new(std::io::Cursor::new(bytes.to_vec())).unwrap();
    let mut zipped = Vec::new();
    std::io::Read::read_to_end(
        &mut z.by_name(&format!("{id}/positions.parquet")).unwrap(),
        &mut zipped,
    )
    .unwrap();
    assert_eq!(
        zipped,
        std::fs::read(dir.join("positions.parquet")).unwrap()
    );

    let replay: Value = s
        .get(&format!("/trials/{id}/replay?max_frames=5"))
        .await
        .json()
        .await
        .unwrap();
    assert!(!replay["frames"].as_array().unwrap().is_empty(), "{replay}");
    assert_eq!(replay["partial"], false, "{replay}");
    assert_eq!(replay["series"]["t"].as_array().unwrap().len(), table.rows);
    let c: Value = s
        .get(&format!("/compare?ids={id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(c["trials"][0]["summary"]["ticks"], table.rows, "{c}");
}
