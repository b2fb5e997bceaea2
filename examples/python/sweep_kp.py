"""A worked example of swarmlab from Python: sweep Kp, plot E(t), drive a running station.

    python examples/python/sweep_kp.py [--out DIR] [--station URL] [--token TOKEN]

1. Sweeps the proportional gain Kp of the monomodal regulation scenario (short trials, two
   seeds each) and prints the sweep table (a pandas DataFrame).
2. Plots E(t) (percent of its running maximum) of one trial per Kp with matplotlib into
   DIR/ebar-vs-kp.png, reading each trial's recording as data frames.
3. Evaluates the controller once on the final positions of the fastest-converging trial.
4. With a station (--station, or $SWARMLAB_URL; token from --token or $SWARMLAB_TOKEN):
   starts a trial, streams frames, raises Kp live, waits for the frames to show it, and
   stops the trial.
"""

import argparse
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import swarmlab  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "config" / "scenarios" / "monomodal-regulation.toml"
SHORT = {"sim.duration": 1.0, "agents.count": 60, "grid.mesh": 64}


def sweep_and_plot(out: Path):
    table = swarmlab.sweep(SCENARIO, vary={"control.kp": [5, 10, 20, 40]}, seeds=2, jobs=2,
                           set=SHORT, out=out / "sweep")
    print(table[["control.kp", "seed", "final_ebar_pct", "final_kl", "status"]])
    fig, ax = plt.subplots(figsize=(6, 4))
    for _, row in table[table["seed"] == table["seed"].min()].iterrows():
        m = swarmlab.read_recording(row["dir"]).metrics
        ax.plot(m["t"], m["ebar_pct"], label=f"Kp = {row['control.kp']}")
    ax.set_xlabel("t (virtual time)")
    ax.set_ylabel("E(t) (%)")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("monomodal regulation: E(t) per Kp")
    fig.tight_layout()
    png = out / "ebar-vs-kp.png"
    fig.savefig(png, dpi=100)
    print(f"plot: {png}")
    return table


def controller_on(rec: swarmlab.Recording):
    """The controller on the last recorded positions (metres back to domain units)."""
    cfg = rec.config_dict
    last = rec.positions[rec.positions["tick"] == rec.positions["tick"].max()]
    scale = 2 * np.pi / cfg["arena"]["width_m"]
    pos = last[["x_m", "y_m"]].to_numpy() * scale
    c = swarmlab.Controller(dim=2, mesh=cfg["grid"]["mesh"], kp=cfg["control"]["kp"],
                            bandwidth=cfg["density"]["bandwidth"], kernel=cfg["kernel"],
                            desired=cfg["desired"])
    u = c.velocities(pos)
    print(f"controller on {len(pos)} agents: mean |u| = {np.linalg.norm(u, axis=1).mean():.4f}, "
          f"||e||^2 = {c.l2_error_sq:.4g}, KL = {c.kl:.4g}")


def drive(url: str, token: str):
    st = swarmlab.Station(url, token=token)
    print(f"station {url}: {st.status()['state']}")
    trial = st.start("monomodal-regulation", set={"sim.duration": 120, "agents.count": 60})
    st.wait(lambda s: s["state"] == "running" and s["tick"] > 10)
    for i, frame in enumerate(st.stream()):
        print(f"  tick {frame['tick']}: E = {frame['metrics']['ebar_pct']:.2f} %, Kp = {frame['kp']}")
        if i == 4:
            break
    ack = st.set_params(kp=35.0)
    print(f"Kp -> 35 from tick {ack['tick']}")
    for frame in st.stream():
        if frame["tick"] >= ack["tick"]:
            print(f"  tick {frame['tick']}: Kp = {frame['kp']}")
            break
    try:
        st.set_params(kp=-1)
    except swarmlab.StationError as e:
        print(f"refused as expected: {e.problem['detail']}")
    st.stop(trial["id"])
    st.wait(lambda s: s["state"] == "idle")
    rec = st.recording(trial["id"], Path(tempfile.mkdtemp()) / trial["id"])
    print(f"recorded {len(rec.metrics)} ticks, final E {rec.summary['final_ebar_pct']:.2f} %")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--station", default=os.environ.get("SWARMLAB_URL"))
    ap.add_argument("--token", default=os.environ.get("SWARMLAB_TOKEN"))
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="swarmlab-example-"))
    out.mkdir(parents=True, exist_ok=True)
    table = sweep_and_plot(out)
    best = table.loc[table["final_ebar_pct"].idxmin()]
    controller_on(swarmlab.read_recording(best["dir"]))
    if a.station:
        drive(a.station, a.token)
    else:
        print("no station given (--station URL or SWARMLAB_URL): skipped driving one")


if __name__ == "__main__":
    main()
