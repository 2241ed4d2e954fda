"""Hypothesis: random valid graphs (n = 2..8 followers) and random sequences of link losses, link
returns, ACE spikes and operator commands. After every step the applied graph is valid (every
active follower reaches the leader), its removed set is exactly the LOST + ISOLATED followers, it is
``rewire(base, removed)``, and the epoch counts the graph changes."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.topology import Topology
from gcs.security import (
    Decision,
    DecisionKind,
    SecurityCommandError,
    SecurityConfig,
    SecuritySchema,
    Status,
    TickObs,
    VehicleObs,
    rewire,
    same_graph,
)
from tests.test_security_rewiring import valid_graphs

K = DecisionKind
LEADER = 1

step = st.one_of(
    st.tuples(st.just("links"), st.integers(0, 2**9 - 1), st.integers(1, 60)),  # down mask, ticks
    st.tuples(st.just("links"), st.just(0), st.integers(1, 60)),                  # every link up
    st.tuples(st.just("spike"), st.integers(0, 8), st.floats(0.0, 500.0)),        # one entry high
    st.tuples(st.just("spike"), st.integers(1, 8), st.floats(100.0, 500.0)),      # a follower's, over
    st.tuples(st.just("flat"), st.floats(0.0, 50.0), st.just(0.0)),               # every entry equal
    st.tuples(st.just("isolate"), st.integers(0, 9), st.just(0.0)),               # follower index
    st.tuples(st.just("rejoin"), st.integers(0, 9), st.just(0.0)),
    st.tuples(st.just("set"), st.sampled_from(["full", "line"]), st.just(0.0)),
)


def check(s: SecuritySchema) -> None:
    t = s.topology
    assert t.is_valid(), t
    removed = {s.node_of(x) for x in s.config.follower_sysids
               if s.status(x) not in (Status.ACTIVE, Status.REJOINING)}
    staged = {s.node_of(x) for x in s.config.follower_sysids if s.status(x) is Status.REJOINING}
    assert set(t.isolated) == removed
    # a rejoining follower hears the leader only: pinned, no edge
    assert staged <= set(t.pinned) and not [e for e in t.edges if staged & set(e)]
    rest = rewire(s.base, removed | staged, s.config.rewire_rule).topology
    assert t.edges == rest.edges and set(t.pinned) == set(rest.pinned) | staged
    assert len(s.eigenvalues) == t.n - len(removed)


@settings(max_examples=150, deadline=None)
@given(base=valid_graphs(), rule=st.sampled_from(["bridge", "nearest"]),
       steps=st.lists(step, min_size=1, max_size=25))
def test_property_random_losses_rejoins_and_commands_keep_the_graph_valid(
        base: Topology, rule: str, steps: list[tuple[str, Any, Any]]) -> None:
    n = base.n
    followers = tuple(range(2, 2 + n))
    ids = (LEADER, *followers)
    s = SecuritySchema(SecurityConfig(
        leader_sysid=LEADER, follower_sysids=followers, base=base, lam_lo=0.05, lam_hi=5.0,
        rewire_rule=rule, rejoin_after_s=0.1, arm_after_s=0.0, ace_holdoff_s=0.2, ace_threshold=5.0))
    t = 0.0
    down: set[int] = set()
    entries = {x: 0.0 for x in ids}
    epoch, graph, changes = 0, s.topology, 0
    for kind, a, b in steps:
        ds: list[Decision] = []
        if kind == "links":
            down = {x for k, x in enumerate(ids) if int(a) >> k & 1}
            for _ in range(int(b)):
                t = round(t + 0.02, 9)
                ds += s.tick(TickObs(t, {x: VehicleObs(x, x not in down, ace_entry=entries[x])
                                         for x in ids}))
                check(s)
            entries = dict.fromkeys(ids, 0.0)
        elif kind == "spike":
            entries = dict.fromkeys(ids, 0.0)
            entries[ids[int(a) % len(ids)]] = float(b)
        elif kind == "flat":
            entries = dict.fromkeys(ids, float(a))
        elif kind == "set":
            ds.append(s.set_topology(t, str(a)))
        else:
            # an index past the followers names no follower (or the leader): must be refused
            who = followers[int(a)] if int(a) < n else int(a) - n + 1
            try:
                if kind == "isolate":
                    ds.append(s.isolate(t, who))
                else:
                    ds.append(s.rejoin(t, who))
            except SecurityCommandError:
                pass
        check(s)
        for d in ds:
            assert d.after.is_valid()
            if d.changed:
                changes += 1
            assert same_graph(d.before, graph)
            graph = d.after
            assert d.epoch == epoch + d.changed
            epoch = d.epoch
        # one decision per real change: a follower lost and not back is never reported twice
        lost = [d.sysid for d in ds if d.kind is K.LINK_LOST]
        assert len(lost) == len(set(lost))
        assert same_graph(graph, s.topology)
    assert s.epoch == changes
    for x in followers:  # a follower whose link is down is never in the graph
        if x in down:
            assert s.status(x) is not Status.ACTIVE
