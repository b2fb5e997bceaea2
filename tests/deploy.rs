//! Deployment files: compose.yaml's structure, docker/Dockerfile's COPY sources, docker/build.sh syntax.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde_yaml::Value;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn compose() -> Value {
    let text = std::fs::read_to_string(root().join("compose.yaml")).unwrap();
    let mut v: Value = serde_yaml::from_str(&text).unwrap();
    v.apply_merge().unwrap();
    v
}

fn strings(v: &Value) -> Vec<String> {
    v.as_sequence()
        .map(|s| {
            s.iter()
                .map(|x| match x {
                    Value::String(s) => s.clone(),
                    other => serde_yaml::to_string(other).unwrap().trim().to_string(),
                })
                .collect()
        })
        .unwrap_or_default()
}

fn service<'a>(c: &'a Value, name: &str) -> &'a Value {
    c["services"]
        .get(name)
        .unwrap_or_else(|| panic!("compose.yaml: no service {name}"))
}

fn assert_healthcheck(s: &Value, name: &str) {
    let test = strings(&s["healthcheck"]["test"]);
    assert!(
        test.iter().any(|t| t.contains("/api/v1/health")),
        "{name}: healthcheck must probe /api/v1/health, got {test:?}"
    );
}

#[test]
fn compose_has_station_and_four_sim_robots() {
    let c = compose();
    let services = c["services"].as_mapping().unwrap();
    let names: BTreeSet<String> = services
        .keys()
        .filter_map(|k| k.as_str().map(String::from))
        .collect();
    for n in [
        "station",
        "robot-1",
        "robot-2",
        "robot-3",
        "robot-4",
        "station-lab",
    ] {
        assert!(names.contains(n), "missing service {n}: {names:?}");
    }

    let station = service(&c, "station");
    let cmd = strings(&station["command"]);
    assert_eq!(cmd.first().map(String::as_str), Some("serve"));
    assert!(cmd.iter().any(|a| a == "station.spawn_sim_robots=false"));
    assert!(cmd.iter().any(|a| a.contains("0.0.0.0:7400")));
    // the robot-sims' default pose port (the robot port + 1), on the compose network
    assert!(cmd
        .iter()
        .any(|a| a == "camera.pose_listen=\"0.0.0.0:7401\""));
    assert!(station.get("profiles").is_none(), "station runs by default");
    assert_healthcheck(station, "station");
    let vols = strings(&station["volumes"]);
    assert!(vols.iter().any(|v| v.starts_with("trials:")), "{vols:?}");
    assert!(c["volumes"].get("trials").is_some());

    let mut ids = BTreeSet::new();
    for i in 1..=4 {
        let name = format!("robot-{i}");
        let r = service(&c, &name);
        assert!(r.get("profiles").is_none(), "{name} runs by default");
        assert!(
            r["depends_on"].get("station").is_some(),
            "{name} depends on station"
        );
        let cmd = strings(&r["command"]);
        assert_eq!(cmd.first().map(String::as_str), Some("robot-sim"), "{name}");
        let arg = |flag: &str| {
            cmd.iter()
                .position(|a| a == flag)
                .and_then(|p| cmd.get(p + 1))
                .cloned()
                .unwrap_or_else(|| panic!("{name}: no {flag}"))
        };
        assert_eq!(arg("--station"), "station:7400", "{name}");
        ids.insert(arg("--id").parse::<u16>().unwrap());
        let nets = strings(&r["networks"]);
        assert_eq!(nets, strings(&station["networks"]), "{name}: same network");
    }
    assert_eq!(ids, (1..=4).collect(), "robot ids 1..=4, once each");
}

#[test]
fn compose_robots_get_their_own_keys_never_the_master_and_the_config_loads() {
    let c = compose();
    let env = |name: &str| -> Vec<(String, String)> {
        service(&c, name)["environment"]
            .as_mapping()
            .unwrap()
            .iter()
            .map(|(k, v)| {
                (
                    k.as_str().unwrap().to_string(),
                    v.as_str().unwrap().to_string(),
                )
            })
            .collect()
    };
    let station = env("station");
    let var = |e: &[(String, String)], name: &str| {
        e.iter().find(|(k, _)| k == name).map(|(_, v)| v.clone())
    };
    let master = var(&station, "SWARMLAB__LINK__MASTER_SECRET").expect("the station's master");
    assert!(master.contains("SWARMLAB_MASTER_SECRET:?"), "{master}");
    let mut keys = BTreeSet::new();
    for i in 1..=4 {
        let robot = env(&format!("robot-{i}"));
        // its own key only: no master, no fleet secret, no other configuration secret
        assert_eq!(robot.len(), 1, "robot-{i}: {robot:?}");
        let key = var(&robot, "SWARMLAB_ROBOT_KEY").expect("a robot key");
        assert!(
            key.starts_with(&format!("${{SWARMLAB_ROBOT_KEY_{i}:?")),
            "robot-{i}: {key}"
        );
        keys.insert(key);
    }
    assert_eq!(keys.len(), 4, "four distinct keys");
    // the station's command and environment give a valid configuration
    // ${VAR:?message} (a value the operator must give) -> a test value of 32 characters
    let resolve = |v: &str| {
        if v.starts_with("${") && v.contains(":?") {
            "0123456789abcdef0123456789abcdef".to_string()
        } else {
            v.to_string()
        }
    };
    let vars: Vec<(String, String)> = station
        .iter()
        .map(|(k, v)| (k.clone(), resolve(v)))
        .collect();
    let env = swarmlab::config::env_overrides(vars);
    let mut tree = swarmlab::config::Config::load_tree(None, &env).unwrap();
    let cmd = strings(&service(&c, "station")["command"]);
    for w in cmd.windows(2).filter(|w| w[0] == "--set") {
        swarmlab::config::apply_override(&mut tree, &w[1]).unwrap();
    }
    let cfg = swarmlab::config::Config::check_tree("compose station", tree)
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!cfg.station.spawn_sim_robots);
    assert_eq!(cfg.robots.ids, [1, 2, 3, 4]);
    assert!(cfg.http.token.is_some(), "the published API needs a token");
    // secrets are required from the operator, never defaulted in the file
    for (k, v) in &station {
        if k.ends_with("SECRET") || k.ends_with("TOKEN") {
            assert!(v.starts_with("${") && v.contains(":?"), "{k}={v}");
        }
    }
}

#[test]
fn compose_publishes_only_the_api_on_host_loopback() {
    let c = compose();
    let station = service(&c, "station");
    assert_eq!(
        strings(&station["ports"]),
        ["127.0.0.1:${SWARMLAB_HTTP_PORT:-8080}:8080"]
    );
    let cmd = strings(&station["command"]);
    assert!(cmd.contains(&"--idle".to_string()));
    // the image keeps config/ in /etc/swarmlab; the working directory is the data's parent
    let presets = cmd
        .iter()
        .position(|a| a == "--scenarios")
        .map(|p| &cmd[p + 1]);
    assert_eq!(presets.map(String::as_str), Some("/etc/swarmlab/scenarios"));
    assert!(root().join("config/scenarios").is_dir());
    for i in 1..=4 {
        let r = service(&c, &format!("robot-{i}"));
        assert!(r.get("ports").is_none(), "robot-{i} publishes nothing");
        assert_eq!(r["restart"].as_str(), Some("unless-stopped"));
    }
}

#[test]
fn compose_lab_profile_passes_camera_and_publishes_robot_port() {
    let c = compose();
    let lab = service(&c, "station-lab");
    assert_eq!(strings(&lab["profiles"]), ["lab"]);
    let cmd = strings(&lab["command"]);
    assert_eq!(
        cmd,
        [
            "serve",
            "/etc/swarmlab/lab.toml",
            "--scenarios",
            "/etc/swarmlab/scenarios"
        ]
    );
    assert!(root().join("config/lab.toml").exists());
    let devices = strings(&lab["devices"]);
    assert!(
        devices.iter().any(|d| d.starts_with("/dev/video")),
        "{devices:?}"
    );
    let ports = strings(&lab["ports"]);
    assert!(ports.iter().any(|p| p.ends_with("7400:7400")), "{ports:?}");
    assert_healthcheck(lab, "station-lab");
    let env = lab["environment"].as_mapping().unwrap();
    for k in ["SWARMLAB__HTTP__TOKEN", "SWARMLAB__LINK__MASTER_SECRET"] {
        assert!(env.contains_key(k), "station-lab needs {k}");
    }
}

/// `COPY [--from=..] SRC... DST` sources of the Dockerfile (only those from the build context).
fn dockerfile_copies(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        let Some(rest) = line.strip_prefix("COPY ") else {
            continue;
        };
        let words: Vec<&str> = rest.split_whitespace().collect();
        if words.iter().any(|w| w.starts_with("--from")) {
            continue;
        }
        let args: Vec<&str> = words.into_iter().filter(|w| !w.starts_with("--")).collect();
        if let Some((_dst, srcs)) = args.split_last() {
            out.extend(srcs.iter().map(|s| s.to_string()));
        }
    }
    out
}

#[test]
fn dockerfile_copies_existing_files_and_declares_runtime() {
    let text = std::fs::read_to_string(root().join("docker/Dockerfile")).unwrap();
    let copies = dockerfile_copies(&text);
    assert!(copies.len() >= 5, "{copies:?}");
    // dist/ holds the host-built binary (docker/build.sh image-host), absent until then
    let (host_built, copies): (Vec<String>, Vec<String>) =
        copies.into_iter().partition(|c| c.starts_with("dist/"));
    assert_eq!(host_built, ["dist/swarmlab"]);
    for src in &copies {
        assert!(
            Path::new(&root()).join(src).exists(),
            "Dockerfile copies {src}, which does not exist"
        );
    }
    // every [[bench]] target in Cargo.toml must be in the build context
    assert!(copies.iter().any(|c| c == "benches"));
    assert!(text.contains("FROM rust:1-bookworm AS builder"));
    assert!(text.contains("FROM debian:bookworm-slim"));
    assert!(text.contains("docker/build.sh build"));
    // both paths share one runtime stage: the binary comes from the stage SWARMLAB_BINARY names
    assert!(text.contains("ARG SWARMLAB_BINARY=builder"));
    assert!(text.contains("FROM scratch AS host"));
    assert!(text.contains("FROM ${SWARMLAB_BINARY} AS binary"));
    assert!(text.contains("COPY --from=binary /out/swarmlab /usr/local/bin/swarmlab"));
    assert_eq!(text.matches("FROM debian:bookworm-slim").count(), 1);
    assert!(!text.contains("# syntax="), "no frontend image to pull");
    assert!(text.contains("swarmlab-entrypoint"));
    for secret in ["FLEET_SECRET=", "TOKEN="] {
        assert!(!text.contains(secret), "no secret in the image: {secret}");
    }
    assert!(text.contains("HEALTHCHECK") && text.contains("/api/v1/health"));
    assert!(text.contains("VOLUME"));
    assert!(text.contains("EXPOSE 8080 7400 7401"));
    let user = text
        .lines()
        .filter_map(|l| l.trim().strip_prefix("USER "))
        .next_back()
        .expect("a USER line");
    assert!(
        !user.starts_with("root") && !user.starts_with('0'),
        "{user}"
    );
}

#[test]
fn build_script_is_valid_bash_and_overrides_target_cpu() {
    let script = root().join("docker/build.sh");
    let ok = std::process::Command::new("bash")
        .arg("-n")
        .arg(&script)
        .status()
        .unwrap();
    assert!(ok.success(), "bash -n docker/build.sh");
    let out = std::process::Command::new("bash")
        .arg(&script)
        .args(["--dry-run", "build"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let steps = String::from_utf8_lossy(&out.stdout);
    assert!(steps.contains("scripts/install-vision-deps.sh"), "{steps}");
    assert!(
        steps.contains("cargo build --release --locked --bin swarmlab --features vision"),
        "{steps}"
    );
    assert!(steps.contains("strip --strip-debug"), "{steps}");
    let text = std::fs::read_to_string(&script).unwrap();
    assert!(text.contains("target-cpu=x86-64-v3"));
}

fn dry_run(env: &[(&str, &str)], args: &[&str]) -> String {
    let out = std::process::Command::new("bash")
        .arg(root().join("docker/build.sh"))
        .arg("--dry-run")
        .args(args)
        // the steps name the default target directory whatever the caller's cargo uses
        .env_remove("CARGO_TARGET_DIR")
        .envs(env.iter().copied())
        .output()
        .unwrap();
    assert!(out.status.success(), "{args:?}: {out:?}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn build_script_without_vision_skips_opencv() {
    let no_vision = [("SWARMLAB_FEATURES", "")];
    let steps = dry_run(&no_vision, &["build"]);
    assert!(!steps.contains("install-vision-deps"), "{steps}");
    assert!(!steps.contains("--features"), "{steps}");
    let deps = dry_run(&no_vision, &["runtime-deps"]);
    assert!(deps.contains("tini") && !deps.contains("opencv"), "{deps}");
    let deps = dry_run(&[("SWARMLAB_FEATURES", "vision")], &["runtime-deps"]);
    assert!(deps.contains("libopencv-core406"), "{deps}");
}

#[test]
fn build_script_image_host_builds_the_same_runtime_stage() {
    let steps = dry_run(&[("SWARMLAB_FEATURES", "")], &["image-host"]);
    let lines: Vec<&str> = steps.lines().collect();
    let pos = |needle: &str| {
        lines
            .iter()
            .position(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("no step {needle}: {steps}"))
    };
    assert!(pos("docker/base-images.sh") < pos("cargo build --release"));
    assert!(pos("install -m 0755 target/release/swarmlab dist/swarmlab") < pos(" build -f"));
    let build = lines[pos(" build -f")];
    assert!(build.contains("DOCKER_BUILDKIT=1"), "{build}");
    assert!(
        build.contains("--build-arg SWARMLAB_BINARY=host"),
        "{build}"
    );
    assert!(build.contains("-t swarmlab:latest"), "{build}");
}

#[test]
fn deployment_scripts_are_valid_bash() {
    for s in [
        "docker/base-images.sh",
        "docker/entrypoint.sh",
        "scripts/compose-check.sh",
    ] {
        let ok = std::process::Command::new("bash")
            .arg("-n")
            .arg(root().join(s))
            .status()
            .unwrap();
        assert!(ok.success(), "bash -n {s}");
    }
}

/// Runs docker/entrypoint.sh with `env` in place of the station; its output and status.
fn entrypoint(vars: &[(&str, &str)]) -> (String, String, bool) {
    let out = std::process::Command::new("bash")
        .arg(root().join("docker/entrypoint.sh"))
        .env_clear()
        .env("PATH", std::env::var("PATH").unwrap_or_default())
        .env("SWARMLAB_BIN", "env")
        .envs(vars.iter().copied())
        .output()
        .unwrap();
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        out.status.success(),
    )
}

#[test]
fn entrypoint_reads_secret_files_into_the_environment() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("fleet_secret");
    std::fs::write(&file, "s3cret-from-a-file\n").unwrap();
    let (out, err, ok) =
        entrypoint(&[("SWARMLAB__LINK__FLEET_SECRET_FILE", file.to_str().unwrap())]);
    assert!(ok, "{err}");
    assert!(
        out.lines()
            .any(|l| l == "SWARMLAB__LINK__FLEET_SECRET=s3cret-from-a-file"),
        "{out}"
    );
    assert!(
        !out.contains("_FILE="),
        "the _FILE variable is removed: {out}"
    );

    let (_, err, ok) = entrypoint(&[("SWARMLAB__HTTP__TOKEN_FILE", "/nonexistent/token")]);
    assert!(!ok);
    assert!(
        err.contains("SWARMLAB__HTTP__TOKEN_FILE=/nonexistent/token: not a readable file"),
        "{err}"
    );
    let (_, err, ok) = entrypoint(&[
        ("SWARMLAB__LINK__FLEET_SECRET_FILE", file.to_str().unwrap()),
        ("SWARMLAB__LINK__FLEET_SECRET", "also-set"),
    ]);
    assert!(!ok && err.contains("give one"), "{err}");
}
