"""Topologies, H = L + Delta (12), presets and link loss."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.paper import LAMBDA_INTERVAL
from gcs.control.topology import Topology, TopologyError, custom, full, line, preset


def test_line_eigenvalues_closed_form() -> None:
    for n in (1, 2, 4, 7):
        t = line(n)
        expected = sorted(2 - 2 * math.cos((2 * k - 1) * math.pi / (2 * n + 1)) for k in range(1, n + 1))
        np.testing.assert_allclose(t.eigenvalues(), expected, atol=1e-12)
    ev = line(4).eigenvalues()
    assert ev[0] == pytest.approx(0.1206, abs=1e-4) and ev[-1] == pytest.approx(3.532, abs=1e-3)


def test_full_eigenvalues_closed_form() -> None:
    for n in (1, 3, 4, 6):
        np.testing.assert_allclose(full(n).eigenvalues(), [1.0] + [n + 1.0] * (n - 1), atol=1e-12)
    t = full(4)
    np.testing.assert_allclose(t.H(), 5 * np.eye(4) - np.ones((4, 4)))  # L_K4 + I


def test_matrices_of_line() -> None:
    t = line(4)
    np.testing.assert_array_equal(t.pinning(), np.diag([1.0, 0, 0, 0]))
    np.testing.assert_array_equal(t.H(), [[2, -1, 0, 0], [-1, 2, -1, 0], [0, -1, 2, -1], [0, 0, -1, 1]])
    np.testing.assert_array_equal(t.H(), t.H().T)
    assert t.laplacian().sum(axis=1).tolist() == [0, 0, 0, 0]
    assert t.neighbours(2) == (1, 3)


def test_normalization_and_structure_errors() -> None:
    t = Topology(n=3, edges=((2, 1), (1, 2), (3, 2)), pinned=(2, 2))
    assert t.edges == ((1, 2), (2, 3)) and t.pinned == (2,)
    with pytest.raises(TopologyError, match="self loop on follower 2"):
        Topology(n=3, edges=((2, 2),), pinned=(1,))
    with pytest.raises(TopologyError, match=r"out of range 1\.\.3"):
        Topology(n=3, edges=((0, 1),), pinned=(1,))
    with pytest.raises(TopologyError, match="out of range"):
        Topology(n=3, edges=(), pinned=(4,))
    with pytest.raises(TopologyError, match="isolated follower 3"):
        Topology(n=3, edges=((1, 3),), pinned=(1,), isolated=frozenset({3}))
    with pytest.raises(TopologyError, match="n:"):
        Topology(n=0, edges=(), pinned=())


def test_cut_off_follower_is_named() -> None:
    with pytest.raises(TopologyError, match="follower 3 cannot reach the leader"):
        custom(4, [(1, 2), (3, 4)], [1])
    with pytest.raises(TopologyError, match="follower 1 cannot reach the leader"):
        custom(2, [(1, 2)], [])


def test_preset_names() -> None:
    assert preset("full").name == "full" and preset("line", 3).n == 3
    with pytest.raises(TopologyError, match="valid names: full, line"):
        preset("ring")


def test_without_semantics() -> None:
    t = line(4).without(4)
    assert t.isolated == frozenset({4}) and t.edges == ((1, 2), (2, 3)) and t.name == "line-without4"
    assert t.active() == (1, 2, 3)
    t.validate()
    np.testing.assert_allclose(t.eigenvalues(), line(3).eigenvalues(), atol=1e-12)
    assert t.H()[3].tolist() == [0, 0, 0, 0]
    # Removing the middle of a line cuts the tail off: validate() names the first one.
    cut = line(4).without(2)
    with pytest.raises(TopologyError, match="follower 3 cannot reach the leader"):
        cut.validate()
    # Removing a pinned node of the full graph keeps the rest connected.
    f = full(4).without(1)
    assert f.pinned == (2, 3, 4) and all(1 not in e for e in f.edges)
    np.testing.assert_allclose(f.eigenvalues(), [1.0, 4.0, 4.0], atol=1e-12)
    # Twice: both isolated.
    assert f.without(2).isolated == frozenset({1, 2})
    with pytest.raises(TopologyError):
        Topology(n=4, edges=(), pinned=(1,), isolated=frozenset({1}))


def test_default_interval_covers_presets_and_removals() -> None:
    for t in (full(4), line(4)):
        for tt in [t] + [t.without(i) for i in range(1, 5)]:
            if tt.is_valid():
                ev = tt.eigenvalues()
                assert LAMBDA_INTERVAL[0] <= ev[0] and ev[-1] <= LAMBDA_INTERVAL[1], (tt.name, ev)


def test_dict_roundtrip() -> None:
    t = full(4).without(3)
    d = t.to_dict()
    assert d["isolated"] == [3] and d["name"] == "full-without3"
    assert Topology.from_dict(d) == t
    with pytest.raises(TopologyError, match="misses key"):
        Topology.from_dict({"edges": []})


def test_scales_to_1000() -> None:
    t = line(1000)
    ev = t.eigenvalues()
    assert ev.shape == (1000,) and ev[0] > 0
    assert ev[0] == pytest.approx(2 - 2 * math.cos(math.pi / 2001), rel=1e-6)
    rng = random.Random(0)
    n = 1000
    edges = [(rng.randrange(1, i), i) for i in range(2, n + 1)]
    custom(n, edges, [1]).validate()


@st.composite
def connected_graphs(draw: st.DrawFn) -> tuple[int, list[tuple[int, int]], list[int]]:
    n = draw(st.integers(1, 12))
    perm = draw(st.permutations(list(range(1, n + 1))))
    # Random spanning tree on the followers (each new node attaches to an earlier one).
    edges = [(perm[k], perm[draw(st.integers(0, k - 1))]) for k in range(1, n)]
    extra = draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)), max_size=10))
    edges += [(a, b) for a, b in extra if a != b]
    pinned = draw(st.lists(st.integers(1, n), min_size=1, max_size=n))
    return n, edges, pinned


@settings(max_examples=60, deadline=None)
@given(connected_graphs())
def test_random_connected_graphs_have_pd_H(g: tuple[int, list[tuple[int, int]], list[int]]) -> None:
    n, edges, pinned = g
    t = custom(n, edges, pinned)
    H = t.H()
    np.testing.assert_array_equal(H, H.T)
    ev = t.eigenvalues()
    assert ev[0] > 1e-9
    np.linalg.cholesky(H)
    # Gershgorin: H's spectrum is within [0, 2 max degree + 1].
    assert ev[-1] <= 2 * t.adjacency().sum(axis=1).max() + 1 + 1e-9


@settings(max_examples=40, deadline=None)
@given(connected_graphs(), st.data())
def test_unpinned_component_is_rejected(
    g: tuple[int, list[tuple[int, int]], list[int]], data: st.DataObject
) -> None:
    n, edges, pinned = g
    # Add a separate component of followers n+1..n+k with no pinning: the first is named.
    k = data.draw(st.integers(1, 3))
    extra = [(n + i, n + i + 1) for i in range(1, k)]
    with pytest.raises(TopologyError, match=f"follower {n + 1} cannot reach the leader"):
        custom(n + k, edges + extra, pinned)
    t = Topology(n=n + k, edges=tuple(edges + extra), pinned=tuple(pinned))
    assert np.linalg.eigvalsh(t.H())[0] < 1e-9
