"""Controller(**snapshot) against `swarmlab control --snapshot` on the same snapshot."""

import json
import os
import sys
import threading

import numpy as np
import pytest

import swarmlab
from conftest import run_cli

RNG = np.random.default_rng(7)


def snapshot(dim=2, n=60, mesh=48, **extra):
    pos = RNG.uniform(-np.pi, np.pi, size=(n, dim))
    snap = {
        "dim": dim,
        "mesh": mesh,
        "kp": 12.0,
        "law": "tracking",
        "bandwidth": 0.35,
        "kernel": {"kind": "repulsive", "length": 1.0, "strength": 1.0, "images": 2},
        "desired": {"modes": [{"mean": [0.5] * dim, "kappa": [1.5] * dim, "weight": 1.0}]},
        "positions": pos.tolist(),
    }
    snap.update(extra)
    return snap


def cli_eval(cli, tmp_path, snap):
    p = tmp_path / "snap.json"
    p.write_text(json.dumps(snap))
    return json.loads(run_cli(cli, "control", "--snapshot", str(p)).stdout)


@pytest.mark.parametrize("dim,law", [(1, "tracking"), (2, "tracking"), (2, "paper"), (3, "tracking")])
def test_velocities_equal_the_cli_to_1e_12(cli, tmp_path, dim, law):
    snap = snapshot(dim=dim, n=50, mesh=32 if dim == 3 else 48, law=law)
    ref = cli_eval(cli, tmp_path, snap)
    c = swarmlab.Controller(**snap)
    pos = np.array(snap["positions"])
    u = c.velocities(pos)
    assert u.shape == pos.shape and u.dtype == np.float64
    np.testing.assert_allclose(u, np.array(ref["velocities"]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.interaction(pos), np.array(ref["interaction"]), rtol=0, atol=1e-12)
    assert c.l2_error_sq == pytest.approx(ref["l2_error_sq"], rel=1e-12, abs=0)
    assert c.kl == pytest.approx(ref["kl"], rel=1e-12, abs=0)
    # again on the same positions (the held target's flux reused): still the CLI's figures
    np.testing.assert_allclose(c.velocities(pos), np.array(ref["velocities"]), rtol=0, atol=1e-12)
    # the snapshot's own positions when none are given, and evaluate() as the CLI prints it
    out = c.evaluate()
    np.testing.assert_allclose(out["velocities"], np.array(ref["velocities"]), rtol=0, atol=1e-12)
    assert set(out) == set(ref)


def test_a_controller_without_positions_takes_any_swarm(cli, tmp_path):
    snap = snapshot(n=40)
    settings = {k: v for k, v in snap.items() if k != "positions"}
    c = swarmlab.Controller(**settings)
    assert c.agents is None
    with pytest.raises(swarmlab.ConfigError, match="positions"):
        c.velocities()
    small = np.array(snap["positions"][:7])
    ref_small = cli_eval(cli, tmp_path, {**snap, "positions": small.tolist()})
    np.testing.assert_allclose(c.velocities(small), ref_small["velocities"], rtol=0, atol=1e-12)
    assert c.agents == 7
    big = np.array(snap["positions"])
    ref_big = cli_eval(cli, tmp_path, snap)
    np.testing.assert_allclose(c.velocities(big), ref_big["velocities"], rtol=0, atol=1e-12)
    assert c.agents == 40


def test_out_non_contiguous_input_and_a_thread_pool(cli, tmp_path):
    snap = snapshot(n=30)
    ref = np.array(cli_eval(cli, tmp_path, snap)["velocities"])
    pos = np.array(snap["positions"])
    c = swarmlab.Controller(threads=1, **snap)
    out = np.empty_like(pos)
    got = c.velocities(pos, out=out)
    assert got is out
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    # a Fortran-ordered copy and a plain list of lists give the same
    np.testing.assert_allclose(c.velocities(np.asfortranarray(pos)), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.velocities(pos.tolist()), ref, rtol=0, atol=1e-12)
    with pytest.raises(swarmlab.ConfigError, match="C-contiguous"):
        c.velocities(pos, out=np.asfortranarray(out))
    # positions outside the domain are wrapped, as the CLI wraps them
    np.testing.assert_allclose(c.velocities(pos + 2 * np.pi), ref, rtol=0, atol=1e-9)


def test_every_thread_choice_gives_the_same_velocities(cli, tmp_path):
    # a swarm large enough that the per-agent loops split across a pool's
    # threads; one thread evaluates on the caller's thread alone, with no pool of its own
    kernel = {"kind": "repulsive", "length": 1.0, "strength": 1.0, "images": 0}
    snap = snapshot(n=9000, mesh=64, kernel=kernel)
    pos = np.array(snap["positions"])
    ref = np.array(cli_eval(cli, tmp_path, snap)["velocities"])
    tasks = lambda: len(os.listdir("/proc/self/task"))  # noqa: E731
    before = tasks()
    serial = swarmlab.Controller(threads=1, **snap)
    got = serial.velocities(pos)
    assert tasks() == before, "threads=1 started threads"
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    for threads in (2, None):
        c = swarmlab.Controller(threads=threads, **snap)
        np.testing.assert_allclose(c.velocities(pos), ref, rtol=0, atol=1e-12)


def test_fields_of_the_last_evaluation():
    snap = snapshot(n=80, mesh=40)
    c = swarmlab.Controller(**snap)
    with pytest.raises(RuntimeError, match="velocities"):
        c.density()
    c.velocities(np.array(snap["positions"]))
    rho, rho_d = c.density(), c.desired_density()
    assert rho.shape == (40, 40) and rho_d.shape == (40, 40)
    h2 = (2 * np.pi / 40) ** 2
    assert rho.sum() * h2 == pytest.approx(80, rel=1e-9)
    assert rho_d.sum() * h2 == pytest.approx(80, rel=1e-6)
    assert c.velocity_field().shape == (2, 40, 40)
    nodes = c.nodes()
    assert nodes[0] == pytest.approx(-np.pi) and nodes.shape == (40,)
    m = c.metrics()
    assert m["l2_error_sq"] == c.l2_error_sq and m["kl"] == c.kl
    assert "Controller(dim=2, mesh=40" in repr(c)


def test_bad_snapshots_name_the_key():
    snap = snapshot()
    with pytest.raises(swarmlab.ConfigError, match="^kp"):
        swarmlab.Controller(**{**snap, "kp": -1.0})
    with pytest.raises(swarmlab.ConfigError, match="mesh"):
        swarmlab.Controller(**{**snap, "mesh": 4000})
    with pytest.raises(swarmlab.ConfigError, match="kpp"):
        swarmlab.Controller(**{**snap, "kpp": 1.0})
    with pytest.raises(swarmlab.ConfigError, match="bandwidth: must be finite"):
        swarmlab.Controller(**{**snap, "bandwidth": float("nan")})
    c = swarmlab.Controller(**snap)
    with pytest.raises(swarmlab.ConfigError, match=r"needs an \(N, 2\) array"):
        c.velocities(np.zeros((5, 3)))
    with pytest.raises(swarmlab.ConfigError, match=r"positions\[1\]: must be finite"):
        c.velocities(np.array([[0.0, 0.0], [np.inf, 0.0]]))
    with pytest.raises(swarmlab.ConfigError, match="threads"):
        swarmlab.Controller(threads=0, **snap)
    assert issubclass(swarmlab.ConfigError, ValueError)


def test_the_gil_is_released_while_computing():
    # With a switch interval far longer than the test, the interpreter never takes the GIL from
    # a running thread: the main thread runs again only when the worker gives the GIL up. The
    # worker holds it from its start to its call; had the call held it too, the main thread
    # would run again only once the worker had finished.
    snap = snapshot(n=20000, mesh=128)
    c = swarmlab.Controller(threads=1, **snap)
    pos = np.array(snap["positions"])
    in_call, done = threading.Event(), threading.Event()

    def work():
        in_call.set()
        c.velocities(pos)
        done.set()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    try:
        t = threading.Thread(target=work)
        t.start()
        ran_during_the_call = in_call.is_set() and not done.is_set()
        t.join()
    finally:
        sys.setswitchinterval(interval)
    assert ran_during_the_call
