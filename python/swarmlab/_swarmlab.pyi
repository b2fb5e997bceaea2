"""Type stubs of the native module swarmlab._swarmlab (built from python/src by maturin)."""

import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

class ConfigError(ValueError):
    """A configuration, snapshot or argument that is not valid; the message names the key."""

class TrialError(RuntimeError):
    """A trial or sweep that could not run to its end."""

class RecordingError(ValueError):
    """A recording file that cannot be read; the message names the file, line and column."""

ArrayLike2 = Union[npt.NDArray[np.float64], npt.ArrayLike]

class Controller:
    """The controller of one snapshot (the keys of ``swarmlab control --snapshot``: ``dim``,
    ``mesh``, ``kp`` (1/time), ``law``, ``bandwidth`` (domain units), ``kernel``, ``desired``,
    optional ``positions``, and every other control key the snapshot accepts). Domain
    [-pi, pi)^dim, nondimensional time. ``threads``: how many threads an evaluation uses (1: the calling thread alone)."""

    def __init__(self, *, threads: Optional[int] = None, **snapshot: Any) -> None: ...
    @staticmethod
    def for_trial(
        scenario: Optional[Union[str, "os.PathLike[str]"]] = None,
        set: Optional[Union[Mapping[str, Any], Sequence[str], str]] = None,
    ) -> "Controller":
        """The built-in law of a headless trial of ``scenario`` with ``set`` overrides; called
        on a ``TickState`` it returns that tick's built-in inputs (bit for bit)."""
    def __call__(self, state: Any) -> npt.NDArray[np.float64]:
        """The built-in law as a controller: ``velocities(state.positions,
        rho_d=state.rho_d, rho_d_dot=state.rho_d_dot)``."""
    def velocities(
        self,
        positions: Optional[ArrayLike2] = None,
        out: Optional[npt.NDArray[np.float64]] = None,
        rho_d: Optional[npt.NDArray[np.float64]] = None,
        rho_d_dot: Optional[npt.NDArray[np.float64]] = None,
    ) -> npt.NDArray[np.float64]:
        """(N, dim) positions (domain units) -> (N, dim) velocities (domain units per unit
        time); GIL released; ``out`` receives them when given. ``rho_d``, ``rho_d_dot`` (both
        or neither, shape (mesh,) * dim): the target in place of the snapshot's."""
    def interaction(self, positions: Optional[ArrayLike2] = None) -> npt.NDArray[np.float64]:
        """(N, dim) direct interaction sums (domain units per unit time)."""
    def evaluate(self, positions: Optional[ArrayLike2] = None) -> Dict[str, Any]:
        """``velocities``, ``interaction``, ``l2_error_sq``, ``kl`` as the CLI prints them."""
    @property
    def l2_error_sq(self) -> Optional[float]:
        """||rho_d - rho||^2 of the last evaluation (agents^2 per domain volume)."""
    @property
    def kl(self) -> Optional[float]:
        """KL divergence of the last evaluation (nats)."""
    def metrics(self) -> Dict[str, Optional[float]]:
        """``l2_error_sq`` and ``kl`` of the last evaluation."""
    def density(self) -> npt.NDArray[np.float64]:
        """rho at the nodes, shape (mesh,) * dim, indexed [i_x, i_y, i_z] (agents per volume)."""
    def desired_density(self) -> npt.NDArray[np.float64]:
        """rho_d at the nodes, shape (mesh,) * dim (agents per domain volume)."""
    def velocity_field(self) -> npt.NDArray[np.float64]:
        """U at the nodes, shape (dim,) + (mesh,) * dim (domain units per unit time)."""
    def nodes(self) -> npt.NDArray[np.float64]:
        """Node coordinates along each axis, shape (mesh,) (domain units)."""
    @property
    def dim(self) -> int: ...
    @property
    def mesh(self) -> int: ...
    @property
    def agents(self) -> Optional[int]:
        """The swarm size planned for (None before the first evaluation)."""

def run_trial(
    scenario: Optional[str],
    set: List[str],
    robots: int,
    out: str,
    controller: Optional[Callable[[Any], Any]] = None,
) -> None: ...
def snapshot_of(scenario: Optional[str], set: List[str]) -> str: ...
def sweep(
    scenario: str,
    vary: List[str],
    seeds: int,
    set: List[str],
    robots: Optional[int],
    out: str,
    jobs: int,
) -> str: ...
def read_table(
    dir: str, name: str
) -> Optional[Tuple[List[Tuple[str, Union[npt.NDArray[Any], Tuple[npt.NDArray[np.int32], List[str]]]]], bool]]: ...
def read_events(path: str) -> Tuple[str, bool]: ...
def check_recording(dir: str) -> str: ...
