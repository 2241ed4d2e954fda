"""Rewiring rules (bridge / nearest) and the eigenvalue-coverage helpers of gcs.security."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.topology import Topology, custom, full, line
from gcs.security import covered, covering_interval, rewire, same_graph, sparser

RULES = ("bridge", "nearest")


# ------------------------------------------------------------------------------------ line(4)
@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize(
    ("lost", "edges", "pinned"),
    [
        (1, ((2, 3), (3, 4)), (2,)),   # leader-2-3-4: 2 pinned
        (2, ((1, 3), (3, 4)), (1,)),
        (3, ((1, 2), (2, 4)), (1,)),   # 1-2-4
        (4, ((1, 2), (2, 3)), (1,)),
    ],
)
def test_line4_single_loss(rule: str, lost: int, edges: tuple, pinned: tuple) -> None:
    r = rewire(line(4), [lost], rule)
    assert r.topology.edges == edges
    assert r.topology.pinned == pinned
    assert r.topology.isolated == {lost}
    assert r.topology.is_valid() and r.orphans_pinned == ()
    # the result is a path of 3 followers, one pinned end: line(3)'s spectrum
    assert np.allclose(r.topology.eigenvalues(), line(3).eigenvalues())


@pytest.mark.parametrize("rule", RULES)
def test_line4_two_adjacent_losses_chain_the_gap(rule: str) -> None:
    r = rewire(line(4), [2, 3], rule)
    assert r.topology.edges == ((1, 4),) and r.topology.pinned == (1,)
    r = rewire(line(4), [1, 2], rule)
    assert r.topology.edges == ((3, 4),) and r.topology.pinned == (3,)


# ------------------------------------------------------------------------------------ line(8)
@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize(
    ("lost", "edges", "pinned"),
    [
        ((3, 5), ((1, 2), (2, 4), (4, 6), (6, 7), (7, 8)), (1,)),
        ((1, 8), ((2, 3), (3, 4), (4, 5), (5, 6), (6, 7)), (2,)),
        ((4, 5, 6), ((1, 2), (2, 3), (3, 7), (7, 8)), (1,)),
        ((1, 2, 3, 4, 5, 6, 7), (), (8,)),
    ],
)
def test_line8_losses(rule: str, lost: tuple, edges: tuple, pinned: tuple) -> None:
    r = rewire(line(8), lost, rule)
    assert r.topology.edges == edges and r.topology.pinned == pinned
    assert r.topology.is_valid()
    # a line stays a line: the spectrum of a path with one pinned end of the surviving length
    assert np.allclose(r.topology.eigenvalues(), line(8 - len(lost)).eigenvalues())


def test_line8_order_of_losses_does_not_matter() -> None:
    for rule in RULES:
        a = rewire(rewire(line(8), [3], rule).topology, [5], rule).topology
        b = rewire(line(8), [5, 3], rule).topology
        assert same_graph(a, b)


# ------------------------------------------------------------------------- where the rules differ
RING = custom(4, [(1, 2), (2, 3), (3, 4), (1, 4)], [1], name="ring")


def test_bridge_chains_the_neighbours_and_moves_the_pin() -> None:
    r = rewire(RING, [1], "bridge")
    assert r.topology.edges == ((2, 3), (2, 4), (3, 4))  # 2-4 bridges the gap left by 1
    assert r.topology.pinned == (2,)
    assert r.added_edges == ((2, 4),) and r.added_pins == (2,)
    assert "added edges 2-4" in r.describe() and "pinned 2" in r.describe()


def test_nearest_pins_the_first_orphan_and_adds_no_edge_it_does_not_need() -> None:
    r = rewire(RING, [1], "nearest")
    assert r.topology.edges == ((2, 3), (3, 4)) and r.topology.pinned == (2,)
    assert r.added_edges == () and r.added_pins == (2,)


def test_nearest_links_an_orphan_to_the_largest_live_predecessor() -> None:
    # leader-1-2, 3 and 4 hang on 2 only through 5 ... : 1 pinned, 1-2, 2-5, 5-3, 5-4
    t = custom(5, [(1, 2), (2, 5), (3, 5), (4, 5)], [1])
    r = rewire(t, [5], "nearest")
    assert r.added_edges == ((2, 3), (3, 4))  # 3 -> 2 (largest reaching j < 3), then 4 -> 3
    b = rewire(t, [5], "bridge")
    assert b.added_edges == ((2, 3), (3, 4))  # bridge: chain of 5's neighbours 2, 3, 4
    assert r.topology.is_valid() and b.topology.is_valid()


def test_bridge_star_centre_loss_is_a_chain_not_a_clique() -> None:
    star = custom(5, [(1, 2), (1, 3), (1, 4), (1, 5)], [1], name="star")
    r = rewire(star, [1], "bridge")
    assert r.topology.edges == ((2, 3), (3, 4), (4, 5)) and r.topology.pinned == (2,)


def test_bridge_on_full_adds_nothing() -> None:
    for i in range(1, 5):
        r = rewire(full(4), [i], "bridge")
        assert r.added_edges == () and r.added_pins == ()
        assert np.allclose(r.topology.eigenvalues(), [1, 4, 4])


def test_bridge_pins_one_neighbour_per_pinned_node_of_a_cluster() -> None:
    # 1 and 2 pinned and linked, 3 hangs on 1, 4 on 2: losing the cluster {1, 2} pins 3 and 4
    t = custom(4, [(1, 2), (1, 3), (2, 4)], [1, 2])
    r = rewire(t, [1, 2], "bridge")
    assert r.topology.edges == ((3, 4),) and r.topology.pinned == (3, 4)


def test_safety_net_pins_orphans_of_an_invalid_base() -> None:
    broken = Topology(n=3, edges=((2, 3),), pinned=(1,))  # 2, 3 never reached the leader
    r = rewire(broken, [1], "bridge")
    assert r.orphans_pinned == (2,) and r.topology.is_valid()
    assert "cut off" in r.describe()


def test_no_removal_is_the_base() -> None:
    r = rewire(line(4), [], "bridge")
    assert same_graph(r.topology, line(4)) and r.topology.name == "line"


def test_bad_rule_and_node_are_rejected() -> None:
    with pytest.raises(ValueError, match="rewire_rule"):
        rewire(line(4), [1], "clique")
    with pytest.raises(ValueError, match="out of range"):
        rewire(line(4), [5], "bridge")


# ---------------------------------------------------------------------------------- coverage
def test_covered_with_tolerance_and_empty_spectrum() -> None:
    assert covered(full(4).eigenvalues(), (1.0, 5.0))
    assert covered([1.0 - 1e-12, 5.0 + 1e-12], (1.0, 5.0))  # round-off at the ends counts as inside
    assert not covered([0.09], (0.1, 5.5))
    assert not covered([5.6], (0.1, 5.5))
    assert covered([], (0.1, 5.5))


def test_covering_interval_keeps_the_old_one_and_moves_only_the_pushed_end() -> None:
    assert covering_interval([0.05, 2.0], (0.1, 5.5), 0.05) == pytest.approx((0.0475, 5.5))
    assert covering_interval([0.5, 8.0], (0.1, 5.5), 0.05) == pytest.approx((0.1, 8.4))
    assert covering_interval([0.5, 2.0], (0.1, 5.5), 0.05) == (0.1, 5.5)


def test_sparser() -> None:
    assert sparser(line(4), full(4)) and not sparser(full(4), full(4))
    assert sparser(custom(4, full(4).edges, [1]), full(4))  # as many edges, fewer pinned


# ------------------------------------------------------------------------- random graphs (property)
@st.composite
def valid_graphs(draw: st.DrawFn) -> Topology:
    """Random edges over n = 2..8 followers and random pinning, made valid by pinning the lowest
    node of every component that does not reach the leader."""
    n = draw(st.integers(2, 8))
    pairs = list(itertools.combinations(range(1, n + 1), 2))
    edges = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=len(pairs)))
    pinned = set(draw(st.lists(st.integers(1, n), unique=True, max_size=n)))
    t = Topology(n=n, edges=tuple(edges), pinned=tuple(pinned))
    while t.unreachable():
        pinned.add(t.unreachable()[0])
        t = Topology(n=n, edges=tuple(edges), pinned=tuple(pinned))
    return t


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_property_rewire_is_valid_for_any_removed_set(data: st.DataObject) -> None:
    base = data.draw(valid_graphs())
    removed = data.draw(st.lists(st.integers(1, base.n), unique=True, max_size=base.n))
    for rule in RULES:
        r = rewire(base, removed, rule)
        t = r.topology
        assert t.is_valid(), (rule, base, removed, t)
        assert r.orphans_pinned == ()  # valid by construction, the safety net never fires
        assert t.isolated == frozenset(removed)
        assert all(i not in e for i in removed for e in t.edges)
        # rewiring only adds: every surviving base edge and pin is kept
        assert {e for e in base.edges if not set(e) & set(removed)} <= set(t.edges)
        assert {p for p in base.pinned if p not in removed} <= set(t.pinned)
        ev = t.eigenvalues()
        assert ev.size == base.n - len(removed) and (ev.size == 0 or ev[0] > 1e-12)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_property_nearest_adds_one_link_per_cut_off_component(data: st.DataObject) -> None:
    """The nearest rule adds exactly one edge or pin per component the removal cut off."""
    base = data.draw(valid_graphs())
    removed = data.draw(st.lists(st.integers(1, base.n), unique=True, max_size=base.n))
    cut = Topology(n=base.n, edges=tuple(e for e in base.edges if not set(e) & set(removed)),
                   pinned=tuple(p for p in base.pinned if p not in removed), isolated=frozenset(removed))
    orphans = set(cut.unreachable())
    components = 0
    while orphans:  # count the connected components among the cut-off followers
        components += 1
        todo = [min(orphans)]
        while todo:
            u = todo.pop()
            if u in orphans:
                orphans.discard(u)
                todo += [w for w in cut.neighbours(u) if w in orphans]
    r = rewire(base, removed, "nearest")
    assert len(r.added_edges) + len(r.added_pins) == components


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_property_bridge_single_loss_is_the_documented_chain(data: st.DataObject) -> None:
    base = data.draw(valid_graphs())
    i = data.draw(st.integers(1, base.n))
    r = rewire(base, [i], "bridge")
    nbrs = base.neighbours(i)
    chain = {(a, b) for a, b in itertools.pairwise(nbrs)}
    expect = {e for e in base.edges if i not in e} | chain
    assert set(r.topology.edges) == expect
    pins = {p for p in base.pinned if p != i}
    if i in base.pinned:
        free = [w for w in nbrs if w not in pins]
        if free:
            pins.add(free[0])
    assert set(r.topology.pinned) == pins
