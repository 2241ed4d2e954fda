"""Luenberger (13) and distributed observers: exact ZOH steps, convergence on random graphs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control import topology
from gcs.control.checks import DimensionError
from gcs.control.model import exosystem, paper_plant
from gcs.control.observers import (
    DiscreteDistributedObserver,
    DiscreteObserver,
    distributed_rhs,
    graph_decay,
    luenberger_rhs,
    zoh,
)

PLANT = paper_plant()
L_GAIN = scipy.signal.place_poles(
    np.asarray(PLANT.A).T, np.asarray(PLANT.C).T, [-3.0, -3.5, -4.0, -4.5]
).gain_matrix.T


@st.composite
def connected_graphs(draw: st.DrawFn, max_n: int = 7) -> topology.Topology:
    """Random undirected follower graph in which every follower reaches the leader."""
    n = draw(st.integers(1, max_n))
    edges = {(draw(st.integers(1, i - 1)), i) for i in range(2, n + 1)}  # spanning tree
    extra = draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)), max_size=2 * n))
    edges |= {(min(a, b), max(a, b)) for a, b in extra if a != b}
    pinned = draw(st.sets(st.integers(1, n), min_size=1, max_size=n))
    top = topology.custom(n, sorted(edges), sorted(pinned))
    top.validate()
    return top


def test_zoh_matches_expm_integral() -> None:
    a = np.array([[0.0, 1.0], [-2.0, -0.3]])
    b = np.array([[0.0], [1.0]])
    ad, bd = zoh(a, b, 0.1)
    assert np.allclose(ad, scipy.linalg.expm(a * 0.1))
    sol = scipy.integrate.solve_ivp(
        lambda t, x: a @ x + b[:, 0], (0, 0.1), [0.0, 0.0], rtol=1e-11, atol=1e-12
    )
    assert np.allclose(bd[:, 0], sol.y[:, -1], atol=1e-9)
    with pytest.raises(ValueError):
        zoh(a, b, 0.0)


def test_discrete_observer_error_dynamics_exact() -> None:
    """For a ZOH plant driven by the same held input the error obeys delta+ = (Ad - Ld C) delta."""
    dt = 0.01
    obs = DiscreteObserver.from_plant(PLANT, L_GAIN, dt)
    ad, bd = zoh(PLANT.A, PLANT.B, dt)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 5, 4))
    xh = x + rng.normal(size=x.shape)
    d0 = xh - x
    for _ in range(50):
        u = rng.normal(size=(3, 5, 2))
        y = x @ np.asarray(PLANT.C).T
        xh = obs.step(xh, u, y)
        x = x @ ad.T + u @ bd.T
    expect = d0 @ np.linalg.matrix_power(obs.error_matrix(), 50).T
    assert np.allclose(xh - x, expect, atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(obs.F))) < 1.0


def test_discrete_observer_converges_and_tracks_moving_target() -> None:
    dt = 0.01
    obs = DiscreteObserver.from_plant(PLANT, L_GAIN, dt)
    ad, bd = zoh(PLANT.A, PLANT.B, dt)
    x = np.array([0.0, 0.0, 31.4, 0.0])
    xh = x + np.array([5.0, -5.0, 2.0, 0.1])
    for k in range(1000):
        u = np.array([np.sin(0.01 * k), 0.01])
        xh = obs.step(xh, u, np.asarray(PLANT.C) @ x)
        x = ad @ x + bd @ u
    assert np.linalg.norm(xh - x) < 1e-4


def test_discrete_observer_rejects_unstable_dt_and_bad_shapes() -> None:
    with pytest.raises(ValueError, match="unstable"):
        DiscreteObserver.from_plant(PLANT, L_GAIN * 50, 1.0)
    with pytest.raises(DimensionError, match=r"L: expected shape \(4, 2\), got \(2, 4\)"):
        DiscreteObserver.from_plant(PLANT, np.zeros((2, 4)), 0.01)


def test_luenberger_rhs_is_eq13() -> None:
    rng = np.random.default_rng(2)
    xh, u, y = rng.normal(size=4), rng.normal(size=2), rng.normal(size=2)
    a, b, c = (np.asarray(m) for m in (PLANT.A, PLANT.B, PLANT.C))
    got = luenberger_rhs(a, b, c, L_GAIN, xh, u, y)
    assert np.allclose(got, a @ xh + b @ u + L_GAIN @ (y - c @ xh))


def test_distributed_rhs_uses_leader_only_on_pinned() -> None:
    top = topology.line(4)  # only follower 1 hears the leader
    a1 = exosystem(0.2)
    vh = np.zeros((4, 2))
    d1 = distributed_rhs(a1, 1.0, top.H(), vh, np.array([1.0, 0.0]))
    assert np.allclose(d1[1:], 0.0) and np.allclose(d1[0], [1.0, 0.0])


@settings(max_examples=30, deadline=None)
@given(top=connected_graphs(), c=st.floats(0.5, 5.0), seed=st.integers(0, 2**16))
def test_distributed_observer_converges_on_random_connected_graphs(
    top: topology.Topology, c: float, seed: int
) -> None:
    a1 = exosystem(np.pi / 20)
    dt = 0.05
    lam_min = float(top.eigenvalues().min())
    rng = np.random.default_rng(seed)
    v0 = np.array([200.0, 0.0])
    vh = v0 + rng.normal(scale=10.0, size=(top.n, 2))
    e0 = np.linalg.norm(vh - v0)
    do = DiscreteDistributedObserver.build(a1, top.H(), c, dt)
    steps = int(np.ceil(8.0 / (c * lam_min) / dt))  # 8 time constants of the slowest mode
    for _ in range(steps):
        vh, v0 = do.step(vh, v0)
    assert np.linalg.norm(vh - v0) < 1e-3 * e0 + 1e-9
    assert np.isclose(np.linalg.norm(v0), 200.0)  # the exosystem is a rotation


def test_distributed_step_matches_ode() -> None:
    top = topology.line(3)
    a1 = exosystem(0.3)
    c, dt = 1.5, 0.2
    v0 = np.array([1.0, 0.5])
    vh = np.array([[0.0, 0.0], [2.0, -1.0], [0.3, 0.3]])
    do = DiscreteDistributedObserver.build(a1, top.H(), c, dt)
    vh1, v01 = do.step(vh, v0)

    def rhs(_t: float, z: np.ndarray) -> np.ndarray:
        v, w = z[:2], z[2:].reshape(3, 2)
        return np.concatenate([a1 @ v, distributed_rhs(a1, c, top.H(), w, v).ravel()])

    sol = scipy.integrate.solve_ivp(rhs, (0, dt), np.concatenate([v0, vh.ravel()]), rtol=1e-11, atol=1e-12)
    assert np.allclose(v01, sol.y[:2, -1], atol=1e-8)
    assert np.allclose(vh1.ravel(), sol.y[2:, -1], atol=1e-8)


def test_isolated_follower_runs_open_loop_and_batch_axis() -> None:
    a1 = exosystem(0.25)
    tops = [topology.full(3), topology.full(3).without(2)]
    hs = np.stack([t.H() for t in tops])
    do = DiscreteDistributedObserver.build(a1, hs, 2.0, 0.1)
    v0 = np.array([[1.0, 0.0], [1.0, 0.0]])
    vh = np.zeros((2, 3, 2))
    vh[1, 1] = [0.0, 3.0]
    vh1, _ = do.step(vh, v0)
    assert np.allclose(vh1[1, 1], scipy.linalg.expm(a1 * 0.1) @ [0.0, 3.0])  # open loop
    single, _ = DiscreteDistributedObserver.build(a1, hs[0], 2.0, 0.1).step(vh[0], v0[0])
    assert np.allclose(vh1[0], single)


def test_graph_decay_requires_symmetric() -> None:
    with pytest.raises(ValueError, match="symmetric"):
        graph_decay(np.array([[1.0, 1.0], [0.0, 1.0]]), 1.0, 0.1)
    with pytest.raises(ValueError, match="c must be > 0"):
        graph_decay(np.eye(2), 0.0, 0.1)


def test_stacked_observers_give_each_run_its_own_observer() -> None:
    # the offline simulator: one Luenberger gain and one graph sequence per run, stacked
    rng = np.random.default_rng(3)
    dt = 0.01
    l2 = scipy.signal.place_poles(
        np.asarray(PLANT.A).T, np.asarray(PLANT.C).T, [-2.0, -2.5, -3.0, -6.0]
    ).gain_matrix.T
    obs = [DiscreteObserver.from_plant(PLANT, L_GAIN, dt), DiscreteObserver.from_plant(PLANT, l2, dt)]
    xh, u, y = rng.normal(size=(2, 5, 4)), rng.normal(size=(2, 5, 2)), rng.normal(size=(2, 5, 2))
    got = DiscreteObserver.stack(obs).step(xh, u, y)
    a1s = [exosystem(np.pi / 20), exosystem(np.pi / 10)]
    graphs = [topology.full(4).H(), topology.line(4).H(), topology.line(4).H()]
    gains = [2.0, 2.0, 0.5]  # a gain per run, folded into the table's decays
    table = DiscreteDistributedObserver.table(
        np.stack([graph_decay(g, c, dt) for g, c in zip(graphs, gains, strict=True)]),
        np.stack([scipy.linalg.expm(np.asarray(a) * dt) for a in a1s]), dt)
    vh, v0 = rng.normal(size=(2, 4, 2)), rng.normal(size=(2, 2))
    pick = np.array([1, 2])  # run 0 on the line graph with c = 2, run 1 on it with c = 0.5
    vh_n, v0_n = table.step(vh, v0, pick)
    for s in range(2):
        np.testing.assert_allclose(got[s], obs[s].step(xh[s], u[s], y[s]), rtol=0, atol=1e-12)
        one = DiscreteDistributedObserver.build(a1s[s], graphs[pick[s]], gains[pick[s]], dt)
        want_vh, want_v0 = one.step(vh[s], v0[s])
        np.testing.assert_allclose(vh_n[s], want_vh, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v0_n[s], want_v0, rtol=0, atol=1e-12)
