"""Recordings as pandas data frames, read by the swarmlab library's recording reader.

A recording is the directory one trial writes (``swarmlab trial run``, ``run_trial``,
``swarmlab serve``): ``metrics``, ``positions``, ``timings`` and, from the station,
``commands`` and ``telemetry`` tables (CSV or Parquet files, as ``recording.format`` said; both
read to the same frames), ``events.jsonl``, ``config.toml`` and, once the trial ended,
``summary.json``. Column units are those of the recording schema (docs/python.md):
``t`` virtual time, positions ``x_m``/``y_m``/``z_m`` in metres, ``theta_rad`` in radians,
``ebar_pct`` percent, timings in microseconds; an empty field reads as NaN.
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

import pandas as pd

from . import _swarmlab

PathLike = Union[str, "os.PathLike[str]"]

TABLES = ("metrics", "positions", "commands", "timings", "telemetry")


def _frame(columns: List[Any]) -> pd.DataFrame:
    data = {}
    for name, values in columns:
        if isinstance(values, tuple):
            codes, categories = values
            data[name] = pd.Categorical.from_codes(codes, categories=categories)
        else:
            data[name] = values
    return pd.DataFrame(data, copy=False)


class Recording:
    """One trial's recording directory, its tables read on first access.

    Attributes (each read once, then kept):

    - ``path`` -- the directory (``pathlib.Path``).
    - ``summary`` -- ``summary.json`` as a dict (None while the trial runs or when it was
      killed): ``final_ebar_pct`` (%), ``final_kl``, ``ticks``, ``sim_time``, ``wall_time_s``
      (s), ``tick_compute_us`` (us), ``kp``, ``bandwidth``, and the station's fields.
    - ``metrics`` -- DataFrame: ``tick``, ``t``, ``l2_error_sq``, ``ebar_pct`` (E(t), %),
      ``kl``, ``min_robot_distance_m`` (m).
    - ``positions`` -- DataFrame: ``tick``, ``t``, ``kind`` (agent, robot, ref), ``index``,
      ``x_m``, ``y_m``, ``z_m`` (m), ``theta_rad`` (rad).
    - ``timings`` -- DataFrame: ``tick``, ``compute_us``, ``latency_us``, ``interval_us`` (us),
      ``skipped_periods``.
    - ``commands``, ``telemetry`` -- DataFrames of a station recording, None headless.
    - ``events`` -- list of dicts (``tick``, ``event``, ``detail``) of ``events.jsonl``.
    - ``config`` -- the resolved configuration as TOML text; ``config_dict`` parsed.
    - ``torn`` -- the tables read so far whose end was torn (a killed process: a CSV file's
      partial last line, a Parquet file's rows after its last checkpoint).
    """

    def __init__(self, path: PathLike) -> None:
        self.path = Path(path)
        if not (self.path / "config.toml").is_file():
            raise _swarmlab.RecordingError(
                f"{self.path}: not a recording (no config.toml)"
            )
        self.torn: List[str] = []

    def table(self, name: str) -> Optional[pd.DataFrame]:
        """Table ``name`` (one of ``metrics``, ``positions``, ``commands``, ``timings``,
        ``telemetry``) as a DataFrame, None when the recording has none."""
        if name not in TABLES:
            raise ValueError(f"table: one of {', '.join(TABLES)}, got {name!r}")
        got = _swarmlab.read_table(str(self.path), name)
        if got is None:
            return None
        columns, torn = got
        if torn and name not in self.torn:
            self.torn.append(name)
        return _frame(columns)

    @cached_property
    def metrics(self) -> pd.DataFrame:
        return self._required("metrics")

    @cached_property
    def positions(self) -> pd.DataFrame:
        return self._required("positions")

    @cached_property
    def timings(self) -> pd.DataFrame:
        return self._required("timings")

    @cached_property
    def commands(self) -> Optional[pd.DataFrame]:
        return self.table("commands")

    @cached_property
    def telemetry(self) -> Optional[pd.DataFrame]:
        return self.table("telemetry")

    @cached_property
    def summary(self) -> Optional[Dict[str, Any]]:
        p = self.path / "summary.json"
        if not p.exists():
            return None
        return json.loads(p.read_text())

    @cached_property
    def events(self) -> List[Dict[str, Any]]:
        return self._events("events.jsonl")

    @cached_property
    def links(self) -> List[Dict[str, Any]]:
        """``links.jsonl`` of a station recording (connection events), [] otherwise."""
        return self._events("links.jsonl")

    @cached_property
    def config(self) -> str:
        return (self.path / "config.toml").read_text()

    @cached_property
    def config_dict(self) -> Dict[str, Any]:
        """The resolved configuration parsed (needs Python 3.11's tomllib)."""
        import tomllib

        return tomllib.loads(self.config)

    def check(self) -> Dict[str, Any]:
        """What ``swarmlab trial check`` reports on this recording (ticks contiguous, torn
        files, latency and compute spread in us, event counts, summary)."""
        return json.loads(_swarmlab.check_recording(str(self.path)))

    def _required(self, name: str) -> pd.DataFrame:
        t = self.table(name)
        if t is None:
            raise _swarmlab.RecordingError(f"{self.path}: no {name} table")
        return t

    def _events(self, file: str) -> List[Dict[str, Any]]:
        p = self.path / file
        if not p.exists():
            return []
        text, torn = _swarmlab.read_events(str(p))
        if torn and file not in self.torn:
            self.torn.append(file)
        return json.loads(text)

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r})"


def read_recording(path: PathLike) -> Recording:
    """Any recording directory (a station's or a headless trial's) as a :class:`Recording`,
    the same object :func:`swarmlab.run_trial` returns."""
    return Recording(path)
