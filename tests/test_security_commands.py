"""Operator commands, gain reports and the configuration of the security schema: good input gives
its decision, bad input raises with a message naming the field and changes nothing."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import pytest

from gcs.control.topology import Topology, custom, full, line
from gcs.security import (
    CommandMode,
    DecisionKind,
    Reset,
    SecurityCommandError,
    SecurityConfig,
    SecurityConfigError,
    SecurityInputError,
    SecuritySchema,
    Status,
    rewire,
    same_graph,
)
from tests.test_security_schema import fleet, make, run, stream

K = DecisionKind


def snapshot(s: SecuritySchema) -> dict[str, Any]:
    """Everything observable plus the private timers (a refused command must not touch them)."""
    return copy.deepcopy({
        "state": s.state_dict(), "epoch": s.epoch, "status": [s.status(x) for x in fleet(s)],
        "vars": {k: v for k, v in vars(s._s).items() if k != "config"},  # its SchemaState
    })


def prepared() -> SecuritySchema:
    """line(4); follower 3 LOST (link down), follower 5 ISOLATED (link up), at t = 2 s."""
    s = make(line(4))
    run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [3] if t >= 0.5 else []))
    s.isolate(1.0, 5)
    run(s, stream(fleet(s), 1.0, 2.0, down=lambda t: [3]))
    return s


# ------------------------------------------------------------------------------- good commands
def test_set_topology_by_preset_name_keeps_removed_nodes_out() -> None:
    s = prepared()
    d = s.set_topology(2.0, "full")
    assert d.kind is K.SET_TOPOLOGY and same_graph(s.base, full(4))
    assert same_graph(d.after, rewire(full(4), [2, 4], "bridge").topology)
    assert d.epoch == 3 and "'line' -> 'full'" in d.reason


def test_set_topology_by_topology_object() -> None:
    s = make(line(4))
    ring = custom(4, [(1, 2), (2, 3), (3, 4), (1, 4)], [1], name="ring")
    d = s.set_topology(0.0, ring)
    assert same_graph(d.after, ring) and d.changed and d.epoch == 1
    again = s.set_topology(0.0, ring)  # the same graph: a decision, no change, same epoch
    assert not again.changed and again.epoch == 1


def test_operator_isolate_an_active_and_a_lost_follower() -> None:
    s = make(line(4))
    d = s.isolate(0.0, 4)
    assert d.kind is K.OPERATOR_ISOLATE and d.actions == (CommandMode(4, 12),)
    assert s.status(4) is Status.ISOLATED and d.after.isolated == {3} and d.epoch == 1
    run(s, stream(fleet(s), 0.0, 1.0, down=lambda t: [2] if t >= 0.5 else []))
    assert s.status(2) is Status.LOST
    d = s.isolate(1.0, 2)  # already out of the graph: now it will not come back by itself
    assert s.status(2) is Status.ISOLATED and not d.changed
    assert run(s, stream(fleet(s), 1.0, 10.0)) == []  # link back for 9 s: no automatic rejoin


def test_operator_rejoin_an_isolated_follower_and_a_lost_one_early() -> None:
    s = prepared()
    run(s, stream(fleet(s), 2.0, 2.5, down=lambda t: [3] if t < 2.2 else []))  # 3's link back at 2.2
    d = s.rejoin(2.5, 5)
    assert d.kind is K.OPERATOR_REJOIN and d.actions == (CommandMode(5, 15), Reset(5))
    assert s.status(5) is Status.REJOINING  # staged: pinned to the leader only until near its slot
    d = s.rejoin(2.5, 3)  # LOST, link up 0.3 s < rejoin_after_s: the operator skips the wait
    assert s.status(3) is Status.REJOINING and d.rejoining == (3, 5)
    assert d.after.edges == ((1, 3),) and d.after.pinned == (1, 2, 4)  # nodes 2 and 4 pinned only


# --------------------------------------------------------------------------------- bad commands
BAD: list[tuple[str, Callable[[SecuritySchema], object], str]] = [
    ("unknown preset", lambda s: s.set_topology(2.0, "ring"), "unknown topology preset 'ring'"),
    ("wrong n", lambda s: s.set_topology(2.0, line(5)), "has 5 followers, the formation has 4"),
    ("unreachable", lambda s: s.set_topology(2.0, Topology(4, ((1, 2),), (1,))), "cannot reach the leader"),
    ("isolated in base", lambda s: s.set_topology(2.0, line(4).without(2)), "isolated [2] given"),
    ("not a topology", lambda s: s.set_topology(2.0, 42), "expected a Topology or a preset name"),  # type: ignore[arg-type]
    ("isolate leader", lambda s: s.isolate(2.0, 1), "is the leader"),
    ("isolate unknown", lambda s: s.isolate(2.0, 9), "9 is not a follower"),
    ("isolate bool", lambda s: s.isolate(2.0, True), "True is not a follower"),
    ("isolate twice", lambda s: s.isolate(2.0, 5), "already isolated"),
    ("rejoin active", lambda s: s.rejoin(2.0, 2), "already active"),
    ("rejoin link down", lambda s: s.rejoin(2.0, 3), "link is down"),
    ("rejoin leader in formation", lambda s: s.rejoin(2.0, 1), "the leader 1 is in the formation already"),
    ("rejoin str", lambda s: s.rejoin(2.0, "4"), "'4' is not a follower"),  # type: ignore[arg-type]
    ("gain lo > hi", lambda s: s.gain_updated(2.0, 3.0, 1.0), "0 < lam_lo <= lam_hi"),
    ("gain lo <= 0", lambda s: s.gain_updated(2.0, 0.0, 1.0), "0 < lam_lo <= lam_hi"),
    ("gain nan", lambda s: s.gain_updated(2.0, math.nan, 1.0), "0 < lam_lo <= lam_hi"),
    ("gain str", lambda s: s.gain_updated(2.0, "a", 1.0), "must be numbers"),  # type: ignore[arg-type]
    ("gain_failed empty", lambda s: s.gain_failed(2.0, "  "), "non-empty string"),
]


@pytest.mark.parametrize(("name", "cmd", "msg"), BAD, ids=[b[0] for b in BAD])
def test_bad_command_raises_and_changes_nothing(name: str, cmd: Callable[[SecuritySchema], object],
                                                msg: str) -> None:
    s = prepared()
    before = snapshot(s)
    with pytest.raises(SecurityCommandError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        cmd(s)
    assert snapshot(s) == before


@pytest.mark.parametrize("t", [1.0, math.nan, math.inf, "soon", True])
def test_bad_time_raises_and_changes_nothing(t: object) -> None:
    s = prepared()  # last call at t = 1.98 s
    before = snapshot(s)
    for cmd in (lambda: s.isolate(t, 2), lambda: s.rejoin(t, 5), lambda: s.set_topology(t, "full"),  # type: ignore[arg-type]
                lambda: s.gain_updated(t, 0.1, 5.5), lambda: s.gain_failed(t, "x")):  # type: ignore[arg-type]
        with pytest.raises(SecurityInputError, match="t_s"):
            cmd()
    assert snapshot(s) == before


def test_a_bool_is_not_a_time() -> None:
    s = make(line(4))
    with pytest.raises(SecurityInputError, match="t_s: expected a number"):
        s.isolate(True, 3)
    assert s.status(3) is Status.ACTIVE


def test_tick_backwards_in_time_is_refused() -> None:
    s = prepared()
    with pytest.raises(SecurityInputError, match="earlier than"):
        run(s, stream(fleet(s), 0.0, 0.1))


def test_status_of_unknown_sysid() -> None:
    with pytest.raises(SecurityCommandError, match="not a follower"):
        make(line(4)).status(42)


# ---------------------------------------------------------------------------------- config
def cfg(**kw: Any) -> SecurityConfig:
    args: dict[str, Any] = {"leader_sysid": 1, "follower_sysids": (2, 3, 4, 5), "base": line(4),
                            "lam_lo": 0.1, "lam_hi": 5.5}
    args.update(kw)
    return SecurityConfig(**args)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"leader_sysid": 0}, "leader_sysid"),
        ({"follower_sysids": (2, 3, 3, 5)}, "follower_sysids: duplicate"),
        ({"follower_sysids": (1, 3, 4, 5)}, "leader sysid 1 is listed"),
        ({"follower_sysids": ()}, "at least one follower"),
        ({"follower_sysids": 5}, "follower_sysids"),
        ({"base": "line"}, "base: expected a Topology"),
        ({"base": line(3)}, "base: topology has 3 followers"),
        ({"base": line(4).without(4)}, "base: must list every follower"),
        ({"base": Topology(4, ((1, 2),), (1,))}, "base: .*cannot reach the leader"),
        ({"lam_lo": 0.0}, "lam_lo"),
        ({"lam_lo": 6.0}, r"lam_lo \(6.0\) must not exceed lam_hi"),
        ({"lam_hi": math.inf}, "lam_hi: must be finite"),
        ({"ace_threshold": 0.0}, "ace_threshold"),
        ({"dominance_share": 1.5}, "dominance_share"),
        ({"ace_holdoff_s": -1.0}, "ace_holdoff_s"),
        ({"arm_after_s": math.nan}, "arm_after_s"),
        ({"rejoin_after_s": "5"}, "rejoin_after_s: expected a number"),
        ({"rewire_rule": "clique"}, "rewire_rule"),
        ({"dense_topology": "ring"}, "dense_topology"),
        ({"isolate_mode": 300}, "isolate_mode"),
        ({"reacquire_mode": 1.5}, "reacquire_mode"),
        ({"resynth_margin": 1.0}, "resynth_margin"),
    ],
)
def test_bad_config_names_the_field(kw: dict[str, Any], field: str) -> None:
    with pytest.raises(SecurityConfigError, match=field):
        cfg(**kw)


def test_config_defaults_and_modes() -> None:
    c = cfg()
    assert c.n == 4 and c.interval == (0.1, 5.5)
    assert (c.isolate_mode, c.reacquire_mode, c.rewire_rule, c.dense_topology) == (12, 15, "bridge", "full")
    with pytest.raises(TypeError, match="SecurityConfig"):
        SecuritySchema({"leader_sysid": 1})  # type: ignore[arg-type]


def test_custom_isolate_mode_is_commanded() -> None:
    s = SecuritySchema(cfg(isolate_mode=11))  # RTL
    assert s.isolate(0.0, 3).actions == (CommandMode(3, 11),)
    assert s.isolate(0.0, 4).to_dict()["actions"][0]["mode_name"] == "RTL"
