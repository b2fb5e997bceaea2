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
    for key in [
        "control.foo:",
        "control.kp:",
        "grid.mesh:",
        "camera.alpha:",
        "link.rate_window_s:",
    ] {
        assert!(err.contains(&format!("  {key}")), "{key} missing:\n{err}");
    }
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
