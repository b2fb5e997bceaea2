//! The binary's operations options: `--log-format json` writes one JSON object per line on
//! stderr (lifecycle events included), a bad `--log-level` and a non-loopback bind without
//! `http.token` are one-line errors with exit status 2.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{free_port, http_get as get};

fn scenarios() -> String {
    format!("{}/config/scenarios", env!("CARGO_MANIFEST_DIR"))
}

#[test]
#[cfg(unix)]
fn serve_with_json_logs_prints_parseable_lines() {
    let dir = tempfile::tempdir().unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let data = dir.path().join("trials");
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarmlab"))
        .args(["serve", "--idle", "--log-format", "json", "--bind", &addr])
        .args(["--scenarios", &scenarios()])
        .args(["--set", "station.listen=\"127.0.0.1:0\""])
        .arg("--set")
        .arg(format!(
            "station.data_root={:?}",
            data.display().to_string()
        ))
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        let r = get(&addr, "/api/v1/robots").unwrap_or_default();
        if r.matches("\"connected\":true").count() == 4 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "robots did not connect: {r}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let exit = child.wait().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(exit.success(), "{exit}: {err}");
    // the user-facing line stays as it was
    assert!(
        out.contains(&format!("swarmlab: serving http://{addr}/")),
        "{out}"
    );
    let lines: Vec<serde_json::Value> = err
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    for l in &lines {
        assert!(l["timestamp"].is_string() && l["level"].is_string(), "{l}");
        assert!(l["message"].is_string(), "{l}");
    }
    let with = |m: &str| lines.iter().filter(|l| l["message"] == m).count();
    assert_eq!(with("robot connected"), 4, "{err}");
    assert_eq!(with("api: serving"), 1, "{err}");
    assert_eq!(with("swarmlab: shutting down"), 1, "{err}");
    let robot = lines
        .iter()
        .find(|l| l["message"] == "robot connected")
        .unwrap();
    assert_eq!(robot["level"], "INFO");
    assert!(robot["robot"].is_u64(), "{robot}");
}

#[test]
fn bad_log_level_is_a_one_line_error() {
    let o = Command::new(env!("CARGO_BIN_EXE_swarmlab"))
        .args(["--log-level", "swarmlab=loud", "config", "check"])
        .arg(format!(
            "{}/config/default.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.starts_with("error: --log-level:"), "{err}");
    let o = Command::new(env!("CARGO_BIN_EXE_swarmlab"))
        .args(["config", "check"])
        .arg(format!(
            "{}/config/default.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .env("SWARMLAB__LOG__FORMAT", "xml")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("log.format"), "{err}");
}

#[test]
fn non_loopback_bind_needs_a_token() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_swarmlab"))
        .current_dir(dir.path())
        .args(["serve", "--idle", "--bind", "0.0.0.0:0"])
        .args(["--set", "station.listen=\"127.0.0.1:0\""])
        .env_remove("SWARMLAB__HTTP__TOKEN")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("http.token"), "{err}");
    assert!(!dir.path().join("data").exists(), "wrote data");
}
