#!/usr/bin/env python3
"""Plots the JSON lines of scripts/bench-scaling.sh: tick time against N and against M."""

import json
import sys

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: plot_scaling.py RAW.jsonl OUT.png")
    rows = [json.loads(line) for line in open(sys.argv[1]) if line.strip()]
    by = lambda s: [r for r in rows if r["series"] == s]
    loads = [r["load_average"][0] for r in rows if r.get("load_average")]
    threads = rows[0]["threads"] if rows else 0
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    ag = by("agents")
    if ag:
        n = [r["agents"] for r in ag]
        a.loglog(n, [r["tick_us"]["p50"] / 1e3 for r in ag], "o-", label="tick p50")
        a.loglog(n, [r["control_us"]["p50"] / 1e3 for r in ag], "s--", label="controller p50")
        a.axhline(50, color="grey", lw=0.8, ls=":")
        a.text(n[0], 55, "50 ms (20 Hz)", fontsize=8, color="grey")
        a.set_xlabel("agents N")
        a.set_ylabel("ms")
        a.set_title(f"d = 2, M = {ag[0]['mesh']} (pairwise below 2000, mesh above)")
        a.legend()
    for s, lab in (("mesh2", "d = 2"), ("mesh3", "d = 3")):
        rs = by(s)
        if rs:
            b.loglog([r["mesh"] for r in rs], [r["tick_us"]["p50"] / 1e3 for r in rs], "o-", label=f"{lab}, N = {rs[0]['agents']}")
    ms = sorted({r["mesh"] for r in rows if r["series"] in ("mesh2", "mesh3")})
    if ms:
        b.set_xticks(ms)
        b.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        b.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        b.tick_params(axis="x", labelsize=7)
    b.set_xlabel("mesh M (nodes per axis)")
    b.set_ylabel("tick p50, ms")
    b.set_title("particle-mesh interaction")
    b.legend()
    load = f"load average {min(loads):.1f} to {max(loads):.1f}" if loads else "load unknown"
    fig.suptitle(f"swarmlab bench, {threads} threads, {load}", fontsize=10)
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
