//! Large swarms controlled with the defaults: 10^4 agents (random start, M = 256, as issue 25
//! measured them) reach a final E of at most 5 % in all four scenarios, with the kernel's
//! mean-field normalisation and nothing else changed. Sized for CI in the debug profile: one
//! time unit per scenario, where E has settled (release runs of the full ten time units give the
//! same figures to 0.1 point; `scripts/large-swarms.sh` runs them and 10^5, 10^6).

mod common;

use swarmlab::config::Config;
use swarmlab::headless::{run_headless, HeadlessOptions};

const SCENARIOS: [&str; 4] = [
    "monomodal-regulation",
    "multimodal-regulation",
    "monomodal-tracking",
    "multimodal-tracking",
];

#[test]
fn ten_thousand_agents_are_controlled_with_the_defaults() {
    let dir = tempfile::tempdir().unwrap();
    for name in SCENARIOS {
        let sets: Vec<String> = [
            "agents.count=10000",
            "grid.mesh=256",
            "agents.init=\"random\"",
            "sim.duration=1.0",
            "output.positions_every=1000",
            "output.plots=false",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let cfg = Config::load(Some(&common::scenario(name)), &sets).unwrap();
        let t0 = std::time::Instant::now();
        let s = run_headless(&cfg, &dir.path().join(name), HeadlessOptions::default()).unwrap();
        eprintln!(
            "{name}: final E {:.2} %, max step {:.3}, {:.1} s",
            s.final_ebar_pct,
            s.max_step.unwrap_or(f64::NAN),
            t0.elapsed().as_secs_f64()
        );
        assert_eq!(s.reason, "completed", "{name}: {:?}", s.instability);
        assert_eq!(s.interaction, "mesh");
        assert!(
            s.final_ebar_pct <= 5.0,
            "{name}: final E {} %",
            s.final_ebar_pct
        );
    }
}
