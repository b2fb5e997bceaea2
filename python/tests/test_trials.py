"""run_trial, read_recording and sweep against the CLI on the same scenario and seed."""

import csv
import json

import numpy as np
import pandas as pd
import pytest

import swarmlab
from conftest import SHORT, run_cli, set_args

# Wall-clock figures: the only summary fields that differ between two runs of one trial.
WALL = {"wall_time_s", "tick_compute_us"}


def summary(path):
    return json.loads((path / "summary.json").read_text())


def test_run_trial_gives_the_cli_summary_bit_for_bit(cli, scenario, tmp_path):
    rec = swarmlab.run_trial(scenario, set=SHORT, out=tmp_path / "py")
    run_cli(cli, "trial", "run", str(scenario), "--out", str(tmp_path / "cli"), "--quiet", *set_args(SHORT))
    ref = summary(tmp_path / "cli")
    assert rec.path == tmp_path / "py"
    assert set(rec.summary) == set(ref)
    for k in set(ref) - WALL:
        assert rec.summary[k] == ref[k], k
    assert rec.summary["ticks"] == 30 and rec.summary["agents"] == 40
    # the deterministic files are byte-identical
    for f in ("metrics.csv", "positions.csv", "events.jsonl", "config.toml"):
        assert (tmp_path / "py" / f).read_bytes() == (tmp_path / "cli" / f).read_bytes(), f


def test_recordings_as_data_frames(cli, scenario, tmp_path):
    run_cli(cli, "trial", "run", str(scenario), "--out", str(tmp_path / "cli"), "--quiet", *set_args(SHORT))
    rec = swarmlab.read_recording(tmp_path / "cli")
    m = rec.metrics
    assert list(m.columns) == ["tick", "t", "l2_error_sq", "ebar_pct", "kl", "min_robot_distance_m"]
    assert m["tick"].dtype == np.int64 and len(m) == 30
    assert (m["tick"] == np.arange(30)).all()
    assert m["min_robot_distance_m"].isna().all()
    assert m["ebar_pct"].iloc[-1] == pytest.approx(rec.summary["final_ebar_pct"], abs=1e-6)
    p = rec.positions
    assert isinstance(p["kind"].dtype, pd.CategoricalDtype)
    assert set(p["kind"].unique()) == {"agent"}
    assert len(p) % 40 == 0 and p["x_m"].dtype == np.float64
    # the last frame: 40 agents in metres inside the arena (2 m x 2 m, twice that periodic)
    last = p[p["tick"] == p["tick"].max()]
    assert len(last) == 40 and last["x_m"].abs().max() <= 2.0
    assert rec.commands is None and rec.telemetry is None
    assert len(rec.timings) == 30
    assert rec.events == [] and rec.links == []  # a headless trial logs no events
    assert rec.config_dict["agents"]["count"] == 40
    check = rec.check()
    assert check["metrics"]["ticks"] == 30 and check["torn"] == []
    assert rec.torn == []


def test_csv_and_parquet_recordings_of_one_trial_read_to_the_same_frames(cli, scenario, tmp_path):
    seeded = {**SHORT, "agents.init": "random", "seed": 7}
    for fmt in ("csv", "parquet"):
        run_cli(cli, "trial", "run", str(scenario), "--out", str(tmp_path / fmt), "--quiet",
                *set_args({**seeded, "recording.format": fmt}))
    csv_rec, pq_rec = (swarmlab.read_recording(tmp_path / f) for f in ("csv", "parquet"))
    assert (tmp_path / "parquet" / "positions.parquet").is_file()
    assert not (tmp_path / "parquet" / "positions.csv").exists()
    for table in ("metrics", "positions"):
        a, b = csv_rec.table(table), pq_rec.table(table)
        assert len(a) > 0
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    t_csv, t_pq = csv_rec.timings, pq_rec.timings  # wall-clock values: the same shape and types
    assert list(t_csv.columns) == list(t_pq.columns) and list(t_csv.dtypes) == list(t_pq.dtypes)
    assert len(t_csv) == len(t_pq) == 30
    assert pq_rec.commands is None and pq_rec.torn == []
    check = pq_rec.check()
    assert check["metrics"]["ticks"] == 30 and check["torn"] == []
    # pandas reads the same file (pyarrow is in the test extra)
    pytest.importorskip("pyarrow")
    direct = pd.read_parquet(tmp_path / "parquet" / "metrics.parquet")
    np.testing.assert_array_equal(direct["ebar_pct"].to_numpy(), csv_rec.metrics["ebar_pct"].to_numpy())


def test_csv_and_parquet_station_recordings_read_to_the_same_frames(scenario, tmp_path):
    lockstep = {**SHORT, "sim.duration": 0.5}
    recs = [swarmlab.run_trial(scenario, set={**lockstep, "recording.format": fmt}, robots=2,
                               out=tmp_path / fmt) for fmt in ("csv", "parquet")]
    assert (tmp_path / "parquet" / "commands.parquet").is_file()
    for table in ("metrics", "positions", "commands"):
        a, b = (r.table(table) for r in recs)
        assert len(a) > 0, table
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert list(recs[1].telemetry.columns) == list(recs[0].telemetry.columns)


def test_a_corrupt_parquet_table_raises_naming_the_file(cli, scenario, tmp_path):
    d = tmp_path / "pq"
    run_cli(cli, "trial", "run", str(scenario), "--out", str(d), "--quiet",
            *set_args({**SHORT, "recording.format": "parquet"}))
    (d / "metrics.parquet").write_bytes(b"PAR1 cut short")
    with pytest.raises(swarmlab.RecordingError, match="metrics.parquet: not a readable Parquet file"):
        swarmlab.read_recording(d).metrics


def test_a_torn_recording_is_read_up_to_its_last_complete_line(cli, scenario, tmp_path):
    d = tmp_path / "cli"
    run_cli(cli, "trial", "run", str(scenario), "--out", str(d), "--quiet", *set_args(SHORT))
    text = (d / "metrics.csv").read_text()
    (d / "metrics.csv").write_text(text + "30,0.3,1e-3")
    rec = swarmlab.read_recording(d)
    assert len(rec.metrics) == 30 and rec.torn == ["metrics"]
    (d / "timings.csv").write_text("tick,compute_us\n0,x\n")
    with pytest.raises(swarmlab.RecordingError, match="timings.csv: line 2: compute_us"):
        rec.table("timings")
    with pytest.raises(swarmlab.RecordingError, match="not a recording"):
        swarmlab.read_recording(tmp_path)


def test_bad_overrides_raise_config_error_naming_the_key(scenario, tmp_path):
    with pytest.raises(swarmlab.ConfigError, match="control.kp"):
        swarmlab.run_trial(scenario, set={"control.kp": -1}, out=tmp_path / "x")
    with pytest.raises(swarmlab.ConfigError, match="nope"):
        swarmlab.run_trial(scenario, set={"control.nope": 1}, out=tmp_path / "y")
    assert not (tmp_path / "x").exists()


def test_run_trial_with_robots_matches_the_cli(cli, scenario, tmp_path):
    short = {**SHORT, "sim.duration": 0.5}
    rec = swarmlab.run_trial(scenario, set=short, robots=2, out=tmp_path / "py")
    run_cli(cli, "trial", "run", str(scenario), "--out", str(tmp_path / "cli"), "--robots", "2", *set_args(short))
    ref = summary(tmp_path / "cli")
    figures = ["name", "reason", "final_ebar_pct", "min_ebar_pct", "final_l2_error_sq", "final_kl",
               "max_kl", "ticks", "sim_time", "agents", "interaction", "law", "kp", "bandwidth",
               "speed_limit", "state"]
    for k in figures:
        assert rec.summary[k] == ref[k], k
    # lockstep: the deterministic files are byte-identical
    for f in ("metrics.csv", "positions.csv", "commands.csv"):
        assert (tmp_path / "py" / f).read_bytes() == (tmp_path / "cli" / f).read_bytes(), f
    assert set(rec.positions["kind"].unique()) >= {"agent", "robot", "ref"}
    assert rec.commands is not None and set(rec.commands["robot"].unique()) == {1, 2}


def test_sweep_as_a_data_frame(cli, scenario, tmp_path):
    short = {**SHORT, "sim.duration": 0.2}
    df = swarmlab.sweep(scenario, vary={"control.kp": [10, 20.5]}, seeds=2, jobs=2, set=short,
                        out=tmp_path / "py")
    assert len(df) == 4 and (df["status"] == "done").all(), df
    assert list(df["control.kp"]) == [10, 10, 20.5, 20.5]
    assert list(df["seed"]) == [df["seed"][0], df["seed"][0] + 1] * 2
    assert df.attrs["path"] == str(tmp_path / "py")
    run_cli(cli, "sweep", str(scenario), "--vary", "control.kp=10,20.5", "--seeds", "2", "--jobs", "2",
            "--out", str(tmp_path / "cli"), "--quiet", *set_args(short))
    # the CLI's table: the same trials, equal to 1e-12 (the last bit of E can differ between
    # the two sweeps' parallel runs, seen as 1 ulp; test_run_trial_* compare one trial bit for bit)
    with open(tmp_path / "cli" / "sweep.csv", newline="") as f:
        ref = list(csv.DictReader(f))
    for col in ("final_ebar_pct", "final_kl"):
        want = [float(r[col]) for r in ref]
        assert list(df[col]) == pytest.approx(want, rel=1e-12, abs=0.0), col
    # every trial's recording is readable
    rec = swarmlab.read_recording(df["dir"][3])
    assert rec.summary["kp"] == 20.5
    # a resumed sweep runs nothing again and gives the same table
    again = swarmlab.sweep(scenario, vary={"control.kp": [10, 20.5]}, seeds=2, jobs=2, set=short,
                           out=tmp_path / "py")
    pd.testing.assert_frame_equal(again.drop(columns="wall_time_s"), df.drop(columns="wall_time_s"))
    with pytest.raises(swarmlab.ConfigError, match="control.kp"):
        swarmlab.sweep(scenario, vary={"control.kp": [-1]}, set=short, out=tmp_path / "bad")
