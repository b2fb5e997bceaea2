//! `swarmlab config check FILE` through the binary: every problem with its key, exit status 2,
//! environment overrides (`SWARMLAB__SECTION__KEY`) applied.

use std::process::Command;

fn check(file: &std::path::Path, env: &[(&str, &str)]) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_swarmlab"));
    cmd.args(["config", "check"]).arg(file);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let o = cmd.output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Asserts that `err` contains every one of `keys`.
fn names_every_key(err: &str, keys: &[&str]) {
    for key in keys {
        assert!(err.contains(key), "{key} missing:\n{err}");
    }
}

#[test]
fn prints_every_problem_with_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("bad.toml");
    std::fs::write(
        &f,
        "[control]\nkp = -1\nfoo = 1\n[grid]\nmesh = 3\n[camera]\nalpha = 5\n[link]\nrate_window_s = 0\n",
    )
    .unwrap();
    let (code, _, err) = check(&f, &[]);
    assert_eq!(code, 2, "{err}");
    names_every_key(
        &err,
        &[
            "  control.foo:",
            "  control.kp:",
            "  grid.mesh:",
            "  camera.alpha:",
            "  link.rate_window_s:",
        ],
    );
    assert!(err.contains("5 problem(s)"), "{err}");
}

#[test]
fn lab_config_passes_with_secrets_from_the_environment() {
    let lab = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/lab.toml");
    let (code, _, err) = check(&lab, &[]);
    assert_eq!(code, 2);
    assert!(err.contains("http.token: required"), "{err}");
    let (code, out, err) = check(
        &lab,
        &[
            ("SWARMLAB__HTTP__TOKEN", "a-long-enough-token-0123"),
            ("SWARMLAB__LINK__FLEET_SECRET", "lab-fleet-secret"),
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("ok"), "{out}");
    let (code, _, err) = check(&lab, &[("SWARMLAB__CONTROL__KP", "-3")]);
    assert_eq!(code, 2);
    assert!(err.contains("control.kp:"), "{err}");
}

#[test]
fn the_stability_guard_refuses_a_step_too_long_and_names_the_keys() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("strong.toml");
    // 10^4 agents with the interaction strength of 10^4 (no mean-field normalisation)
    std::fs::write(
        &f,
        "[agents]\ncount = 10000\n[kernel]\nreference_agents = 10000\n",
    )
    .unwrap();
    let (code, _, err) = check(&f, &[]);
    assert_eq!(code, 2, "{err}");
    names_every_key(
        &err,
        &[
            "kernel.strength",
            "kernel.reference_agents",
            "sim.dt",
            "density.bandwidth",
        ],
    );
    // the defaults' normalisation passes at the same size, and so does `watch`
    std::fs::write(&f, "[agents]\ncount = 10000\n").unwrap();
    let (code, out, err) = check(&f, &[]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("ok"), "{out}");
    let (code, _, err) = check(
        &f,
        &[
            ("SWARMLAB__KERNEL__REFERENCE_AGENTS", "10000"),
            ("SWARMLAB__SIM__STABILITY", "watch"),
        ],
    );
    assert_eq!(code, 0, "{err}");
    // the gain against the step
    let (code, _, err) = check(&f, &[("SWARMLAB__CONTROL__KP", "300")]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("control.kp, sim.dt: Kp * dt = 3.000"), "{err}");
}
