#!/usr/bin/env python3
"""The Python binding's controller against `swarmlab bench`'s control time, same setup.

    python scripts/bench-python.py [--cli target/release/swarmlab] [--agents 100] [--dim 2]
                                   [--mesh 200] [--ticks 2000] [--threads 1] [--rounds 5]

`swarmlab bench --json` times closed-loop ticks and reports `control_us` (desired density,
density estimate, field, sampling; the interaction sum excluded). This script builds the same
controller through `swarmlab.Controller` (the bench's defaults: bandwidth 0.4, the default
repulsive kernel, one von Mises mode at the origin with kappa 1.5, uniform random positions,
tracking law, Kp 20) and times `Controller.velocities(positions, out=u)` per call from Python,
stepping the positions x += dt u (dt = 0.01) between calls as the bench's loop moves them, after
the same 20 warm-up calls. The two alternate, `--rounds` times each, so that a change in the
host's speed during the run reaches both (a virtual machine's speed drifts by tens of percent
over seconds). It prints one JSON object: every round's p50 and p99 in microseconds and its
ratio, and the median of the rounds' ratios. Take figures on an idle machine with the release CLI (`cargo build --release`)
and the extension installed in release (`pip install ./python`); the issue's target is a
binding within 5 % of the bench at N = 100.
"""

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np

import swarmlab

REPO = Path(__file__).resolve().parents[1]


def percentiles(us):
    s = np.sort(np.asarray(us))
    q = lambda p: float(s[int(round((len(s) - 1) * p))])  # noqa: E731 (nearest rank, as the bench)
    return {"p50": q(0.5), "p99": q(0.99)}


def bench_cli(a):
    r = subprocess.run(
        [str(a.cli), "bench", "--dim", str(a.dim), "--mesh", str(a.mesh), "--agents", str(a.agents),
         "--ticks", str(a.ticks), "--threads", str(a.threads), "--json"],
        capture_output=True, text=True, check=True,
    )
    return json.loads(r.stdout)


def bench_binding(a):
    rng = np.random.default_rng(42)
    pos = rng.uniform(-np.pi, np.pi, size=(a.agents, a.dim))
    c = swarmlab.Controller(
        threads=a.threads, dim=a.dim, mesh=a.mesh, kp=20.0, law="tracking", bandwidth=0.4,
        desired={"modes": [{"mean": [0.0] * a.dim, "kappa": [1.5] * a.dim, "weight": 1.0}]},
    )
    u = np.zeros_like(pos)
    for _ in range(min(a.ticks, 20)):
        c.velocities(pos, out=u)
        pos += 0.01 * u
    times = []
    for _ in range(a.ticks):
        t0 = time.perf_counter()
        c.velocities(pos, out=u)
        times.append((time.perf_counter() - t0) * 1e6)
        pos += 0.01 * u
    return percentiles(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cli", type=Path, default=REPO / "target" / "release" / "swarmlab")
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--mesh", type=int, default=200)
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    with open("/proc/loadavg") as f:
        load = [float(x) for x in f.read().split()[:3]]
    rounds = []
    for _ in range(max(a.rounds, 1)):
        cli = bench_cli(a)["control_us"]
        binding = bench_binding(a)
        rounds.append({"bench_control_us": cli, "binding_velocities_us": binding,
                       "ratio_p50": binding["p50"] / cli["p50"]})
    print(json.dumps({
        "agents": a.agents, "dim": a.dim, "mesh": a.mesh, "ticks": a.ticks, "threads": a.threads,
        "rounds": rounds,
        "median_ratio_p50": float(np.median([r["ratio_p50"] for r in rounds])),
        "cli": str(a.cli), "load_average_at_start": load,
    }))


if __name__ == "__main__":
    main()
