"""The security schema driven by synthetic tick streams (plain generators of TickObs, 50 Hz).

The fleet: leader sysid 1, followers sysids 2..5 = topology nodes 1..4 (the paper's UAV1..UAV4).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator

import numpy as np
import pytest

from gcs.control.topology import Topology, custom, full, line
from gcs.security import (
    CommandMode,
    Decision,
    DecisionKind,
    Reset,
    ResyncReference,
    Resynthesize,
    SecurityConfig,
    SecuritySchema,
    Status,
    TickObs,
    UseVirtualLeader,
    VehicleObs,
    rewire,
    same_graph,
)

LEADER = 1
DT = 0.02
K = DecisionKind


def make(base: Topology | None = None, followers: Iterable[int] | None = None,
         **kw: object) -> SecuritySchema:
    base = line(4) if base is None else base
    followers = tuple(range(2, 2 + base.n)) if followers is None else tuple(followers)
    # ace_persist_s 0 and no short-loss resume (restore_after_s huge) unless a test asks: these tests
    # check the rules one at a time (tests/test_security_recovery.py has the recovery rules)
    args: dict[str, object] = {"lam_lo": 0.1, "lam_hi": 5.5, "rejoin_after_s": 2.0, "arm_after_s": 0.0,
                               "ace_holdoff_s": 5.0, "ace_threshold": 10.0, "ace_persist_s": 0.0,
                               "restore_after_s": 1e6}
    args.update(kw)
    return SecuritySchema(SecurityConfig(leader_sysid=LEADER, follower_sysids=followers, base=base, **args))  # type: ignore[arg-type]


Down = Callable[[float], Iterable[int]]
Entries = Callable[[float], dict[int, float]]


def stream(sysids: Iterable[int], t0: float, t1: float, down: Down = lambda t: (),
           entries: Entries = lambda t: {}, unhealthy: Down = lambda t: ()) -> Iterator[TickObs]:
    """Ticks every DT on [t0, t1): ``down(t)`` are the sysids whose link is down at t, ``entries(t)``
    their ACE entries (m^2 s, default 0)."""
    ids = tuple(sysids)
    k = 0
    while (t := round(t0 + k * DT, 9)) < t1:
        dn, en, sick = set(down(t)), entries(t), set(unhealthy(t))
        yield TickObs(t, {s: VehicleObs(s, s not in dn, 0.0 if s not in dn else 1.5,
                                        s not in dn and s not in sick, (0.0, 0.0), en.get(s, 0.0))
                          for s in ids})
        k += 1


def run(schema: SecuritySchema, ticks: Iterable[TickObs]) -> list[Decision]:
    out: list[Decision] = []
    for obs in ticks:
        out += schema.tick(obs)
    return out


def fleet(schema: SecuritySchema) -> tuple[int, ...]:
    return (schema.config.leader_sysid, *schema.config.follower_sysids)


def check_decision(d: Decision, schema: SecuritySchema) -> None:
    """Invariants every decision keeps."""
    assert d.after.is_valid()
    assert np.allclose(d.eigenvalues, d.after.eigenvalues())
    lo, hi = d.interval
    assert d.covered == all(lo - 1e-9 <= e <= hi + 1e-9 for e in d.eigenvalues)
    json.dumps(d.to_dict(), allow_nan=False)
    assert str(d.kind.value) in d.to_dict()["kind"]


# ------------------------------------------------------------------------------------ link loss
@pytest.mark.parametrize("rule", ["bridge", "nearest"])
@pytest.mark.parametrize("base", [full(4), line(4)], ids=["full", "line"])
@pytest.mark.parametrize("node", [1, 2, 3, 4])
def test_link_loss_of_each_follower(base: Topology, node: int, rule: str) -> None:
    s = make(base, rewire_rule=rule)
    sid = s.sysid_of(node)
    ds = run(s, stream(fleet(s), 0.0, 3.0, down=lambda t: [sid] if t >= 1.0 else []))
    assert [d.kind for d in ds] == [K.LINK_LOST]
    d = ds[0]
    check_decision(d, s)
    assert d.t_s == 1.0 and d.sysid == sid and d.epoch == 1 == s.epoch
    assert same_graph(d.before, base)
    assert same_graph(d.after, rewire(base, [node], rule).topology) and same_graph(s.topology, d.after)
    assert d.after.isolated == {node} and d.lost == (sid,) and s.status(sid) is Status.LOST
    expect = [1, 4, 4] if base.name == "full" else line(3).eigenvalues()
    assert np.allclose(d.eigenvalues, expect)
    assert d.covered and d.actions == ()
    assert f"follower {sid}" in d.reason and "link down" in d.reason


def test_line4_loss_of_uav3_is_bridged_1_2_4() -> None:
    s = make(line(4))
    (d,) = run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [4] if t >= 0.5 else []))
    assert d.after.edges == ((1, 2), (2, 4)) and d.after.pinned == (1,)
    assert "added edges 2-4" in d.reason and "0.1981" in d.reason


@pytest.mark.parametrize("rule", ["bridge", "nearest"])
def test_line8_losses_over_time(rule: str) -> None:
    s = make(line(8), rewire_rule=rule, lam_lo=0.03, lam_hi=4.0)
    sid3, sid5 = s.sysid_of(3), s.sysid_of(5)
    ds = run(s, stream(fleet(s), 0.0, 4.0,
                       down=lambda t: ([sid3] if t >= 1 else []) + ([sid5] if t >= 2 else [])))
    assert [(d.kind, d.sysid) for d in ds] == [(K.LINK_LOST, sid3), (K.LINK_LOST, sid5)]
    assert ds[1].after.edges == ((1, 2), (2, 4), (4, 6), (6, 7), (7, 8))
    assert same_graph(ds[0].after, ds[1].before)
    assert all(d.covered for d in ds)
    assert s.removed() == (sid3, sid5)


def test_two_losses_in_one_tick_are_two_decisions_in_follower_order() -> None:
    s = make(line(4))
    ds = run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [4, 3] if t >= 0.5 else []))
    assert [(d.kind, d.sysid, d.epoch) for d in ds] == [(K.LINK_LOST, 3, 1), (K.LINK_LOST, 4, 2)]
    assert ds[0].t_s == ds[1].t_s == 0.5
    assert same_graph(ds[0].after, ds[1].before)
    assert ds[1].after.edges == ((1, 4),) and ds[1].after.pinned == (1,)
    assert ds[0].lost == (3,) and ds[1].lost == (3, 4)
    for d in ds:
        check_decision(d, s)


def test_missing_vehicle_counts_as_link_down_and_unknown_sysids_are_ignored() -> None:
    s = make(line(4))
    obs = TickObs(0.0, {sid: VehicleObs(sid, True) for sid in (1, 2, 3, 4, 99)})  # 5 missing
    (d,) = s.tick(obs)
    assert d.kind is K.LINK_LOST and d.sysid == 5 and "no observation" in d.reason


# ---------------------------------------------------------------------------------- no storms
def test_flapping_link_gives_one_decision_not_one_per_tick() -> None:
    s = make(line(4), rejoin_after_s=2.0)
    flap = lambda t: [4] if round(t / DT) % 2 else []  # noqa: E731  down every other tick
    ds = run(s, stream(fleet(s), 0.0, 10.0, down=flap))
    assert [d.kind for d in ds] == [K.LINK_LOST]  # never up for 2 s in a row: no rejoin either
    ds = run(s, stream(fleet(s), 10.0, 13.0))
    assert [d.kind for d in ds] == [K.REJOIN] and ds[0].t_s == pytest.approx(12.0)


def test_slow_flapping_gives_one_decision_per_real_change() -> None:
    s = make(line(4), rejoin_after_s=2.0)
    # down 1 s, up 3 s, four times: loss, rejoin (2 s after the link is back), ...
    ds = run(s, stream(fleet(s), 0.0, 16.0, down=lambda t: [4] if t % 4.0 < 1.0 else []))
    assert [d.kind for d in ds] == [K.LINK_LOST, K.REJOIN] * 4
    assert [d.t_s for d in ds[:2]] == [0.0, pytest.approx(3.0)]
    assert [d.epoch for d in ds] == list(range(1, 9))


# -------------------------------------------------------------------------------------- rejoin
def test_rejoin_after_rejoin_after_s_and_not_before() -> None:
    s = make(line(4), rejoin_after_s=2.0)
    ds = run(s, stream(fleet(s), 0.0, 4.98, down=lambda t: [4] if 1.0 <= t < 3.0 else [],
                       unhealthy=lambda t: [4]))  # it loiters by itself: never "healthy"
    assert [d.kind for d in ds] == [K.LINK_LOST] and s.status(4) is Status.LOST
    ds = run(s, stream(fleet(s), 4.98, 6.0, unhealthy=lambda t: [4]))
    assert [d.kind for d in ds] == [K.REJOIN]
    d = ds[0]
    assert d.t_s == pytest.approx(5.0) and d.sysid == 4 and d.epoch == 2
    assert d.actions == (CommandMode(4, 15), Reset(4))
    # staged: node 3 (sysid 4) hears the leader only, no neighbour hears it
    assert s.status(4) is Status.REJOINING and d.lost == () and d.rejoining == (4,)
    assert 3 in d.after.pinned and all(3 not in e for e in d.after.edges) and 3 not in d.after.isolated
    assert "link up for 2.00 s" in d.reason
    check_decision(d, s)
    ds = run(s, stream(fleet(s), 6.0, 8.0))  # healthy at its slot: joins the graph after rejoin_settle_s
    assert [d.kind for d in ds] == [K.REJOIN_COMPLETE] and ds[0].t_s == pytest.approx(7.0)
    assert same_graph(ds[0].after, line(4)) and s.status(4) is Status.ACTIVE


def test_rejoin_restores_the_base_minus_the_still_removed() -> None:
    s = make(line(4))
    down = lambda t: ([3] if t >= 1 else []) + ([4] if 2 <= t < 3 else [])  # noqa: E731
    ds = run(s, stream(fleet(s), 0.0, 7.0, down=down))
    assert [(d.kind, d.sysid) for d in ds] == [(K.LINK_LOST, 3), (K.LINK_LOST, 4), (K.REJOIN, 4),
                                               (K.REJOIN_COMPLETE, 4)]
    assert same_graph(ds[-1].after, rewire(line(4), [2], "bridge").topology)


# --------------------------------------------------------------------------- ACE: Fig. 14 shape
def fig14_entries(schema: SecuritySchema, culprit: int, t_fail: float = 20.0,
                  window_s: float = 5.0) -> Entries:
    """Entries of a failure at t_fail, closed over the schema: the culprit's squared error grows fast,
    its graph neighbours are dragged (a third of its growth) while it is in the graph; once it is cut
    off their drag leaves the sliding window linearly over ``window_s``. Everyone carries a small
    steady residual."""
    cut: dict[str, float] = {}

    def f(t: float) -> dict[int, float]:
        grow = 4.0 * max(0.0, t - t_fail) ** 2
        e = {s: 0.3 for s in range(1, 6)}
        e[culprit] += grow
        if schema.status(culprit) is Status.ACTIVE:
            drag = grow / 3
        else:
            t_cut = cut.setdefault("t", t)
            drag = 4.0 * (t_cut - t_fail) ** 2 / 3 * max(0.0, 1.0 - (t - t_cut) / window_s)
        for s in (culprit - 1, culprit + 1):
            if 2 <= s <= 5:
                e[s] += drag
        return e

    return f


def test_isolation_of_a_dominating_follower() -> None:
    s = make(line(4), arm_after_s=5.0, ace_threshold=10.0, dominance_share=0.5, ace_holdoff_s=5.0)
    ds = run(s, stream(fleet(s), 0.0, 60.0, entries=fig14_entries(s, culprit=5)))
    assert [(d.kind, d.sysid) for d in ds] == [(K.ISOLATE, 5)]
    d = ds[0]
    # first tick with ACE = (1.5 + 4 dt^2 (1 + 1/3)) / 10 > 10: dt = sqrt(98.5 * 3 / 16) = 4.29 s
    assert d.t_s == pytest.approx(20.0 + math.sqrt(98.5 * 3 / 16), abs=DT)
    assert d.ace is not None and d.ace > 10.0
    assert d.actions == (CommandMode(5, 12),) and s.status(5) is Status.ISOLATED
    assert d.isolated == (5,) and d.after.isolated == {4}
    assert "holds 7" in d.reason  # 75 % of the entries: (3/4) of the growth plus residuals
    check_decision(d, s)
    # its entry keeps growing while it loiters, but it is out of the graph; its neighbour's drag
    # leaves the window within the holdoff: no further decision


def test_isolated_follower_stays_out_until_an_operator_rejoin() -> None:
    s = make(line(4), arm_after_s=0.0)
    run(s, stream(fleet(s), 0.0, 1.0, entries=lambda t: {5: 1000.0}))
    assert s.status(5) is Status.ISOLATED
    ds = run(s, stream(fleet(s), 1.0, 30.0, down=lambda t: [5] if t < 2 else []))  # down, then up 28 s
    assert ds == [] and s.status(5) is Status.ISOLATED


def test_densify_when_no_follower_dominates() -> None:
    s = make(line(4), arm_after_s=0.0, ace_holdoff_s=5.0)
    ds = run(s, stream(fleet(s), 0.0, 30.0, entries=lambda t: {2: 30, 3: 30, 4: 30, 5: 30}))
    assert [d.kind for d in ds] == [K.DENSIFY]  # then base is full already: nothing more to do
    d = ds[0]
    assert d.t_s == 0.0 and same_graph(d.after, full(4)) and same_graph(s.base, full(4))
    assert d.ace == pytest.approx(12.0) and "25%" in d.reason and d.sysid is None
    check_decision(d, s)


def test_densify_keeps_the_removed_nodes_out() -> None:
    s = make(line(4), arm_after_s=0.0, ace_holdoff_s=1.0)
    ds = run(s, stream(fleet(s), 0.0, 5.0, down=lambda t: [3] if t >= 0.5 else [],
                       entries=lambda t: {2: 30, 4: 30, 5: 30} if t >= 2 else {}))
    assert [d.kind for d in ds] == [K.LINK_LOST, K.DENSIFY]
    assert ds[1].t_s == 2.0  # the holdoff of 1 s after the loss has passed
    assert same_graph(ds[1].after, rewire(full(4), [2], "bridge").topology)


def test_leader_dominance_densifies_rather_than_isolating_the_leader() -> None:
    s = make(line(4))
    (d,) = run(s, stream(fleet(s), 0.0, 0.1, entries=lambda t: {1: 200.0}))
    assert d.kind is K.DENSIFY


def test_non_finite_entries_skip_the_ace_rule() -> None:
    s = make(line(4))
    assert run(s, stream(fleet(s), 0.0, 1.0, entries=lambda t: {3: math.nan, 4: 100.0})) == []
    assert s.ace is None


def test_arm_after_counts_from_the_first_tick() -> None:
    s = make(line(4), arm_after_s=20.0)
    ds = run(s, stream(fleet(s), 100.0, 130.0, entries=lambda t: {5: 1000.0}))
    assert [(d.kind, d.t_s) for d in ds] == [(K.ISOLATE, pytest.approx(120.0))]


def test_holdoff_after_a_topology_decision() -> None:
    s = make(line(4), arm_after_s=0.0, ace_holdoff_s=10.0)
    ds = run(s, stream(fleet(s), 0.0, 30.0, down=lambda t: [2] if t >= 5 else [],
                       entries=lambda t: {4: 1000.0} if t >= 5 else {}))
    assert [(d.kind, d.sysid, d.t_s) for d in ds] == [(K.LINK_LOST, 2, 5.0),
                                                      (K.ISOLATE, 4, pytest.approx(15.0))]


def test_holdoff_also_follows_a_gain_update() -> None:
    s = make(line(4), arm_after_s=0.0, ace_holdoff_s=10.0)
    run(s, stream(fleet(s), 0.0, 1.0))
    s.gain_updated(1.0, 0.1, 5.5)
    ds = run(s, stream(fleet(s), 1.0, 20.0, entries=lambda t: {4: 1000.0}))
    assert [(d.kind, d.t_s) for d in ds] == [(K.ISOLATE, pytest.approx(11.0))]


# --------------------------------------------------------------------------------------- leader
def test_leader_loss_and_restore() -> None:
    s = make(line(4), rejoin_after_s=2.0)
    flap = lambda t: [1] if (t < 5 or round(t / DT) % 2) and t >= 1 else []  # noqa: E731
    ds = run(s, stream(fleet(s), 0.0, 10.0, down=flap))
    assert [d.kind for d in ds] == [K.LEADER_LOST]
    d = ds[0]
    assert d.t_s == 1.0 and d.actions == (UseVirtualLeader(True),) and d.sysid == 1
    assert s.virtual_leader and s.status(1) is Status.LOST and d.virtual_leader
    assert same_graph(d.after, line(4)) and d.epoch == 0 and not d.changed
    ds = run(s, stream(fleet(s), 10.0, 13.0))
    assert [d.kind for d in ds] == [K.LEADER_RESTORED]
    assert ds[0].t_s == pytest.approx(12.0) and ds[0].actions == (
        CommandMode(1, 15), Reset(1), ResyncReference(20.0), UseVirtualLeader(False))
    assert not s.virtual_leader and s.status(1) is Status.ACTIVE


def test_a_lost_leaders_entry_does_not_trigger_the_ace_rule() -> None:
    s = make(line(4), arm_after_s=0.0, ace_holdoff_s=1.0)
    ds = run(s, stream(fleet(s), 0.0, 5.0, down=lambda t: [1], entries=lambda t: {1: 1e6}))
    assert [d.kind for d in ds] == [K.LEADER_LOST]


# ------------------------------------------------------------------------------ re-synthesis
STAR = custom(4, [(1, 2), (1, 3), (1, 4)], [1], name="star")  # eigenvalues 0.2087, 1, 1, 4.791


def star_schema() -> SecuritySchema:
    return make(STAR, lam_lo=0.2, lam_hi=4.8)


def test_spectrum_outside_the_interval_requests_a_resynthesis_then_gain_updated() -> None:
    s = star_schema()
    assert s.covered
    (d,) = run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [2] if t >= 0.5 else []))
    # the star's centre lost: bridged to the path 2-3-4, line(3)'s 0.198 < 0.2
    assert d.kind is K.LINK_LOST and not d.covered and not s.covered
    lo = 0.95 * float(line(3).eigenvalues()[0])
    assert d.actions == (Resynthesize(pytest.approx(lo), 4.8),)
    assert s.pending_interval == pytest.approx((lo, 4.8)) and "OUTSIDE" in d.reason
    check_decision(d, s)
    g = s.gain_updated(1.0, lo, 4.8)
    assert g.kind is K.GAIN_UPDATED and g.covered and g.actions == () and g.epoch == d.epoch
    assert s.covered and s.pending_interval is None and s.interval == pytest.approx((lo, 4.8))
    check_decision(g, s)


def test_a_stale_gain_does_not_clear_the_pending_request_nor_ask_again() -> None:
    s = star_schema()
    run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [2] if t >= 0.5 else []))
    pending = s.pending_interval
    g = s.gain_updated(1.0, 0.2, 4.9)  # an older design: does not cover the current graph
    assert not g.covered and g.actions == () and s.pending_interval == pending
    assert "pending re-synthesis" in g.reason


def test_gain_failed_keeps_the_old_gain_and_a_later_check_asks_again() -> None:
    s = star_schema()
    run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [2] if t >= 0.5 else []))
    f = s.gain_failed(1.0, "status infeasible")
    assert f.kind is K.GAIN_FAILED and not f.covered and f.actions == ()
    assert s.pending_interval is None and s.interval == (0.2, 4.8) and "infeasible" in f.reason
    g = s.gain_updated(2.0, 0.2, 4.8)
    assert len(g.actions) == 1 and isinstance(g.actions[0], Resynthesize)


def test_densify_outside_the_interval_requests_a_resynthesis() -> None:
    s = make(line(4), lam_lo=0.1, lam_hi=3.6)
    (d,) = run(s, stream(fleet(s), 0.0, 0.1, entries=lambda t: {2: 30, 3: 30, 4: 30, 5: 30}))
    assert d.kind is K.DENSIFY and not d.covered
    assert d.actions == (Resynthesize(0.1, pytest.approx(5.25)),)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------- the record
def test_decision_to_dict_is_plain_json_and_round_trips_the_graphs() -> None:
    s = make(line(4))
    (d,) = run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [4] if t >= 0.5 else []))
    doc = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert doc["kind"] == "link_lost" and doc["sysid"] == 4 and doc["epoch"] == 1
    assert doc["changed"] is True and doc["covered"] is True
    assert doc["interval"] == [0.1, 5.5] and doc["lost"] == [4] and doc["isolated"] == []
    assert doc["follower_sysids"] == [2, 3, 4, 5] and doc["leader_sysid"] == 1
    assert same_graph(Topology.from_dict(doc["after"]), d.after)
    assert same_graph(Topology.from_dict(doc["before"]), line(4))
    assert doc["eigenvalues"] == pytest.approx(list(line(3).eigenvalues()))
    (r,) = run(s, stream(fleet(s), 1.0, 4.0))
    assert r.to_dict()["actions"] == [
        {"type": "command_mode", "sysid": 4, "mode": 15, "mode_name": "GUIDED"},
        {"type": "reset", "sysid": 4},
    ]
    json.dumps(s.state_dict(), allow_nan=False)
    assert s.state_dict()["status"] == {"2": "active", "3": "active", "4": "rejoining", "5": "active"}


def test_quiet_ticks_make_no_decision() -> None:
    s = make(full(4))
    assert run(s, stream(fleet(s), 0.0, 60.0, entries=lambda t: {s_: 1.0 for s_ in range(1, 6)})) == []
    assert s.epoch == 0 and s.ace == pytest.approx(0.5)
