"""A client of a running station (``swarmlab serve``): its HTTP API under ``/api/v1`` and the
WebSocket stream of frames, in pure Python (requests and websockets).

Every refusal of the station (a 4xx or 5xx answer) raises :class:`StationError` carrying the
answer's problem details (RFC 9457 JSON: ``type``, ``title``, ``status``, ``detail`` and, for
an invalid value, ``field``). Request bodies are passed through as given, so fields the API
gains need no change here.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Union
from urllib.parse import urlencode, urlsplit, urlunsplit

import requests

from .recording import PathLike, Recording
from .trials import Overrides, overrides


class StationError(RuntimeError):
    """The station refused a request. ``problem`` is its problem-details dict (``type``,
    ``title``, ``status``, ``detail``, perhaps ``field``); ``status`` the HTTP status."""

    def __init__(self, problem: Dict[str, Any], method: str = "", path: str = "") -> None:
        self.problem = problem
        self.status = int(problem.get("status") or 0)
        self.field = problem.get("field")
        detail = problem.get("detail") or problem.get("title") or "refused"
        super().__init__(f"{method} {path}: {self.status} {detail}".strip())


class Station:
    """A running station at ``url`` (``http://127.0.0.1:8080``; a trailing ``/api/v1`` is
    optional). ``token``: the bearer token (``http.token``) for mutating requests and a
    protected stream. ``timeout``: seconds per HTTP request.

    Trial ids default to ``"current"`` (the running trial) where the API allows it. Times in
    answers are the trial's virtual time ``t``; ``tick_rate_hz`` in Hz; ``rtt_ms`` in ms.
    """

    def __init__(self, url: str, token: Optional[str] = None, timeout: float = 10.0) -> None:
        base = url.rstrip("/")
        if base.endswith("/api/v1"):
            base = base[: -len("/api/v1")]
        parts = urlsplit(base)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise ValueError(f"url: expected http://HOST:PORT, got {url!r}")
        self.url = base
        self.token = token
        self.timeout = timeout
        self._http = requests.Session()
        if token:
            self._http.headers["Authorization"] = f"Bearer {token}"

    # -- plumbing -------------------------------------------------------------------------

    def request(self, method: str, path: str, body: Any = None, **params: Any) -> requests.Response:
        """``method`` on ``/api/v1{path}`` with a JSON ``body``; the response, or
        :class:`StationError` for a refusal."""
        kwargs: Dict[str, Any] = {"timeout": self.timeout}
        if params:
            kwargs["params"] = params
        if body is not None:
            kwargs["data"] = json.dumps(body)
            kwargs["headers"] = {"Content-Type": "application/json"}
        elif method in ("POST", "PUT", "PATCH"):
            kwargs["data"] = b""
        r = self._http.request(method, f"{self.url}/api/v1{path}", **kwargs)
        if r.status_code >= 400:
            try:
                problem = r.json()
                if not isinstance(problem, dict):
                    raise ValueError
            except ValueError:
                problem = {"status": r.status_code, "title": r.reason, "detail": r.text[:500]}
            problem.setdefault("status", r.status_code)
            raise StationError(problem, method, path)
        return r

    def _json(self, method: str, path: str, body: Any = None, **params: Any) -> Any:
        return self.request(method, path, body, **params).json()

    # -- state ----------------------------------------------------------------------------

    def health(self) -> Dict[str, Any]:
        """``{"status": "ok", "version": ...}``."""
        return self._json("GET", "/health")

    def status(self) -> Dict[str, Any]:
        """The station's status: ``state`` (idle, running, paused), ``trial`` (its id),
        ``tick``, ``t``, ``tick_rate_hz``, ``robots``, ``params``, ``desired``, ``estop``..."""
        return self._json("GET", "/status")

    def scenarios(self) -> List[Dict[str, Any]]:
        """The scenario presets the station offers (``name``, ``agents``, ``dim``, ...)."""
        return self._json("GET", "/scenarios")

    def trials(self) -> List[Dict[str, Any]]:
        """The recorded trials."""
        return self._json("GET", "/trials")

    def trial(self, trial_id: str) -> Dict[str, Any]:
        """One recorded trial's details."""
        return self._json("GET", f"/trials/{trial_id}")

    def params(self) -> Dict[str, Any]:
        """The live parameters and their ranges."""
        return self._json("GET", "/params")

    def robots(self) -> List[Dict[str, Any]]:
        """The robots: ``id``, ``connected``, ``rtt_ms``, ``battery``, ``held``, ..."""
        return self._json("GET", "/robots")

    # -- trials ---------------------------------------------------------------------------

    def start(
        self,
        scenario: Optional[str] = None,
        *,
        inline: Union[str, Mapping[str, Any], None] = None,
        set: Overrides = None,
    ) -> Dict[str, Any]:
        """Starts a trial: a preset ``scenario`` name, or an ``inline`` scenario (TOML text or
        the same tree as a dict), with ``set`` overrides (``{"control.kp": 10}``). Returns
        ``{"id", "name", "ticks", "dt", "desired"}``."""
        body: Dict[str, Any] = {"overrides": overrides(set)}
        if scenario is not None:
            body["scenario"] = scenario
        if inline is not None:
            body["inline"] = inline
        return self._json("POST", "/trials", body)

    def stop(self, trial_id: str = "current") -> Dict[str, Any]:
        """Stops a trial (its recording is closed and summarised)."""
        return self._json("POST", f"/trials/{trial_id}/stop")

    def pause(self, trial_id: str = "current") -> Dict[str, Any]:
        """Holds a trial: robots stopped, swarm and time still, nothing recorded."""
        return self._json("POST", f"/trials/{trial_id}/pause")

    def resume(self, trial_id: str = "current") -> Dict[str, Any]:
        """Resumes a paused trial."""
        return self._json("POST", f"/trials/{trial_id}/resume")

    def set_params(self, **patch: Any) -> Dict[str, Any]:
        """Changes live parameters of the running trial: ``kp`` (1/time), ``law``,
        ``bandwidth`` (domain units), ``speed_limit`` (None removes it), and any other the API
        takes. Returns the acknowledgement ``{"tick", "t"}`` of the tick it took effect in."""
        return self._json("PATCH", "/trials/current/params", patch)

    def set_desired(self, modes: Union[List[Mapping[str, Any]], Mapping[str, Any]]) -> Dict[str, Any]:
        """Replaces the running trial's desired density: a list of modes (``mean``,
        ``kappa``, ``weight``, optional ``trajectory``) or ``{"modes": [...]}``. Returns the
        acknowledgement ``{"tick", "t"}``."""
        spec = modes if isinstance(modes, Mapping) else {"modes": list(modes)}
        return self._json("PUT", "/trials/current/desired-density", spec)

    # -- safety ---------------------------------------------------------------------------

    def estop(self) -> Dict[str, Any]:
        """Emergency stop: every robot stopped, the running trial ended, the latch set (no
        trial starts and no robot resumes until :meth:`reset`)."""
        return self._json("POST", "/estop")

    def reset(self) -> Dict[str, Any]:
        """Releases the e-stop latch."""
        return self._json("POST", "/estop/reset")

    def stop_robot(self, robot_id: Union[str, int]) -> Dict[str, Any]:
        """Stops one robot and holds it stopped."""
        return self._json("POST", f"/robots/{robot_id}/stop")

    def resume_robot(self, robot_id: Union[str, int]) -> Dict[str, Any]:
        """Lets a held robot drive again."""
        return self._json("POST", f"/robots/{robot_id}/resume")

    # -- recordings -----------------------------------------------------------------------

    def download(self, trial_id: str, name: str, dest: Optional[PathLike] = None) -> Union[bytes, Path]:
        """File ``name`` (``metrics.csv``, ``summary.json``, ...) of a trial's recording: its
        bytes, or written to ``dest`` (a file, or a directory to put it in) and its path."""
        data = self.request("GET", f"/trials/{trial_id}/files/{name}").content
        if dest is None:
            return data
        p = Path(dest)
        if p.is_dir():
            p = p / name
        p.write_bytes(data)
        return p

    def recording(self, trial_id: str, dest: PathLike) -> Recording:
        """Downloads a trial's whole recording (``archive.zip``) into the directory ``dest``
        and reads it as a :class:`Recording`."""
        data = self.request("GET", f"/trials/{trial_id}/archive.zip").content
        out = Path(dest)
        out.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            for member in z.infolist():
                name = os.path.basename(member.filename)
                if member.is_dir() or not name:
                    continue
                (out / name).write_bytes(z.read(member))
        return Recording(out)

    # -- live -----------------------------------------------------------------------------

    def stream(self, every: int = 1, timeout: Optional[float] = 30.0) -> Iterator[Dict[str, Any]]:
        """The station's frames over its WebSocket (``/api/v1/stream``), one dict per tick
        it sends: ``tick``, ``t``, ``agents`` (positions in scenario units, the arena is
        [-pi, pi)^2), ``robots``, ``references``, ``metrics`` (``ebar_pct``, ``kl``, ...),
        ``kp``, ``params``, ``paused`` and ``density`` (a grid every few ticks, else None).
        ``every``: only every N-th tick's frame. ``timeout``: seconds to wait for a frame
        before ``TimeoutError`` (None: forever). Breaking out of the loop closes the socket.
        """
        from websockets.sync.client import connect

        parts = urlsplit(self.url)
        scheme = "wss" if parts.scheme == "https" else "ws"
        query: Dict[str, Any] = {}
        if every != 1:
            query["every"] = every
        url = urlunsplit((scheme, parts.netloc, "/api/v1/stream", urlencode(query), ""))
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        with connect(url, additional_headers=headers, open_timeout=self.timeout, max_size=None) as ws:
            while True:
                msg = ws.recv(timeout=timeout)
                frame = json.loads(msg)
                if isinstance(frame, dict) and frame.get("type", "frame") == "frame":
                    yield frame

    def wait(
        self,
        predicate: Callable[[Dict[str, Any]], bool],
        timeout: float = 30.0,
        interval: float = 0.05,
    ) -> Dict[str, Any]:
        """Polls :meth:`status` until ``predicate(status)`` holds and returns that status;
        ``TimeoutError`` after ``timeout`` seconds."""
        import time

        deadline = time.monotonic() + timeout
        while True:
            st = self.status()
            if predicate(st):
                return st
            if time.monotonic() > deadline:
                raise TimeoutError(f"status did not reach the condition in {timeout} s: {st}")
            time.sleep(interval)

    def __repr__(self) -> str:
        return f"Station({self.url!r})"
