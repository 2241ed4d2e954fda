"""The pure evaluation of a recorded drill: a pass and a fail for every expectation type, and the
decided/undecided rule the harness stops on."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from gcs.drills.matrix import Drill, parse_matrix
from gcs.drills.measure import CommandSent, DecisionSeen, Recording, evaluate, evaluate_all


def _drill(expect: list[dict[str, Any]], actions: list[dict[str, Any]] | None = None) -> Drill:
    acts = actions or [{"at_s": 0.0, "do": "cut", "sysid": 3}, {"at_s": 8.0, "do": "restore", "sysid": 3}]
    raw = {"drill": [{"name": "d", "horizon_s": 100.0, "actions": acts, "expect": expect}]}
    (d,) = parse_matrix(raw).drills()
    return d


def _errors(fn: Any, t_end: float = 40.0, dt: float = 0.1) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """follower s's error fn(s, t) on a 10 Hz grid from -2 s."""
    t = np.arange(-2.0, t_end + 1e-9, dt)
    return {s: (t, np.array([fn(s, x) for x in t])) for s in (2, 3, 4, 5)}


def _one(expect: dict[str, Any], rec: Recording, now: float | None = None, final: bool = True,
         actions: list[dict[str, Any]] | None = None) -> bool | None:
    d = _drill([expect], actions)
    return evaluate(d.expect[0], d, rec, rec.end_s if now is None else now, final).passed


def test_decision_occurs_and_absent() -> None:
    rec = Recording(decisions=[DecisionSeen(0.3, "link_lost", 3, "down"), DecisionSeen(12.0, "rejoin", 3)],
                    end_s=40.0)
    assert _one({"type": "decision_occurs", "kind": "link_lost", "sysid": 3}, rec) is True
    assert _one({"type": "decision_occurs", "kind": "link_lost", "sysid": 4}, rec) is False
    assert _one({"type": "decision_occurs", "kind": "rejoin", "to_s": 10.0}, rec) is False  # too late
    assert _one({"type": "decision_absent", "kind": "isolate"}, rec) is True
    assert _one({"type": "decision_absent", "kind": "link_lost"}, rec) is False
    assert _one({"type": "decision_absent", "kind": "rejoin", "from_s": 13.0}, rec) is True
    # stamped a tick before the command that caused it was sent (t = 0): still inside the window
    early = Recording(decisions=[DecisionSeen(-0.011, "operator_isolate", 3)], end_s=5.0)
    assert _one({"type": "decision_occurs", "kind": "operator_isolate", "sysid": 3}, early) is True
    before = Recording(decisions=[DecisionSeen(-1.5, "link_lost", 3)], end_s=5.0)  # before the drill
    assert _one({"type": "decision_absent", "kind": "link_lost"}, before) is True
    # undecided until the window closes (absent) or the event comes (occurs)
    iso = {"type": "decision_absent", "kind": "isolate", "to_s": 30.0}
    assert _one(iso, rec, now=20.0, final=False) is None
    assert _one(iso, rec, now=30.5, final=False) is True
    assert _one({"type": "decision_occurs", "kind": "isolate"}, rec, now=20.0, final=False) is None
    assert _one({"type": "decision_occurs", "kind": "rejoin"}, rec, now=12.5, final=False) is True


def test_error_max() -> None:
    quiet = Recording(errors=_errors(lambda s, t: 1.0 + 0.1 * s), end_s=40.0)
    # sysid 2 dragged to 7 m at t = 10 s
    dragged = Recording(errors=_errors(lambda s, t: 7.0 if (s == 2 and 10.0 <= t < 10.5) else 1.0),
                        end_s=40.0)
    e = {"type": "error_max", "sysids": "others", "max_m": 5.0, "to_s": 30.0}
    assert _one(e, quiet) is True
    assert _one(e, dragged) is False
    assert _one(e, dragged, now=9.0, final=False) is None
    assert _one(e, dragged, now=10.2, final=False) is False  # decided at the first excess
    # the drill's target (3) is not one of the "others"
    assert _one(e, Recording(errors=_errors(lambda s, t: 50.0 if s == 3 else 1.0), end_s=40.0)) is True
    d = _drill([e])
    v = evaluate(d.expect[0], d, dragged, 40.0, True)
    assert v.measured == pytest.approx(7.0) and v.bound == 5.0 and "sysid 2" in v.detail
    # no samples at all is a failure, not a pass
    assert _one(e, Recording(end_s=40.0)) is False


def test_recovery() -> None:
    e = {"type": "recovery", "sysids": [3], "within_m": 5.0, "from_s": 8.0, "by_s": 30.0, "hold_s": 3.0}
    back = Recording(errors=_errors(lambda s, t: max(0.5, 100.0 - 5.0 * t)), end_s=40.0)  # < 5 m from 19 s
    never = Recording(errors=_errors(lambda s, t: 20.0), end_s=40.0)
    late = Recording(errors=_errors(lambda s, t: max(0.5, 100.0 - 2.0 * t)), end_s=60.0)  # < 5 m from 47.5 s
    # never 3 s in a row within the bound
    flap = Recording(errors=_errors(lambda s, t: 1.0 if int(t) % 2 else 9.0), end_s=40.0)
    assert _one(e, back) is True
    d = _drill([e])
    assert evaluate(d.expect[0], d, back, 40.0, True).measured == pytest.approx(19.1, abs=0.15)
    assert _one(e, never) is False
    assert _one(e, late) is False
    assert _one(e, flap) is False
    assert _one(e, never, now=25.0, final=False) is None  # it may still come back by 30 s
    assert _one(e, never, now=33.5, final=False) is False
    assert _one(e, back, now=23.0, final=False) is True  # held 3 s from 19.1 s: decided early
    # a follower that stops reporting (4, from 15 s) is not known to be within
    t = np.arange(-2.0, 40.0, 0.1)
    early = t < 15.0
    gap = Recording(errors={3: (t, np.full(t.size, 1.0)), 4: (t[early], np.full(int(early.sum()), 1.0))},
                    end_s=40.0)
    assert _one(dict(e, sysids=[3, 4], from_s=14.0, by_s=30.0), gap) is False
    assert _one(dict(e, sysids=[3, 4], from_s=10.0, by_s=30.0), gap) is True  # 10-15 s: both reported


def test_final_mode_and_mode_absent() -> None:
    guided = {s: [(-5.0, "GUIDED")] for s in range(1, 6)}
    loiter = {**guided, 3: [(-5.0, "GUIDED"), (2.0, "LOITER")]}
    back = {**guided, 3: [(-5.0, "GUIDED"), (2.0, "LOITER"), (9.0, "GUIDED")]}
    fm = {"type": "final_mode", "sysids": "all", "mode": "GUIDED", "from_s": 8.0}
    assert _one(fm, Recording(modes=guided, end_s=20.0)) is True
    assert _one(fm, Recording(modes=loiter, end_s=20.0)) is False
    assert _one(fm, Recording(modes=back, end_s=20.0)) is True
    assert _one(fm, Recording(modes=back, end_s=20.0), now=10.0, final=False) is None  # held 1 of 3 s
    assert _one(fm, Recording(modes=back, end_s=20.0), now=12.5, final=False) is True
    assert _one({"type": "final_mode", "sysids": [3], "mode": "LOITER"}, Recording(modes=loiter, end_s=20.0))
    ma = {"type": "mode_absent", "sysids": [3], "mode": "LOITER"}
    assert _one(ma, Recording(modes=guided, end_s=20.0)) is True
    assert _one(ma, Recording(modes=back, end_s=20.0)) is False
    assert _one(dict(ma, from_s=10.0), Recording(modes=back, end_s=20.0)) is True  # over before the window
    assert _one(dict(ma, from_s=5.0), Recording(modes=back, end_s=20.0)) is False  # still in it at 5 s


def test_status_absent() -> None:
    ok = {s: [(-5.0, "active"), (3.0, "rejoining"), (4.0, "active")] for s in range(1, 6)}
    lost = {**ok, 4: [(-5.0, "active"), (0.3, "lost"), (1.0, "active")]}
    e = {"type": "status_absent", "sysids": "all", "status": ["lost", "isolated"], "to_s": 12.0}
    assert _one(e, Recording(statuses=ok, end_s=12.0)) is True
    assert _one(e, Recording(statuses=lost, end_s=12.0)) is False
    assert _one(dict(e, sysids=[2, 3]), Recording(statuses=lost, end_s=12.0)) is True


_CMDS = [{"at_s": 0.0, "do": "isolate", "sysid": 3}, {"at_s": 5.0, "do": "rejoin", "sysid": 3}]


def test_command_ok() -> None:
    e = {"type": "command_ok"}
    both = Recording(commands=[CommandSent(0.0, "isolate 3", True), CommandSent(5.0, "rejoin 3", True)],
                     end_s=9)
    refused = Recording(commands=[CommandSent(0.0, "isolate 3", True),
                                  CommandSent(5.0, "rejoin 3", False, "link is down")], end_s=9)
    one = Recording(commands=[CommandSent(0.0, "isolate 3", True)], commands_pending=1, end_s=9)
    assert _one(e, both, actions=_CMDS) is True
    assert _one(e, refused, actions=_CMDS) is False
    assert _one(e, one, now=6.0, final=False, actions=_CMDS) is None
    assert _one(e, one, actions=_CMDS) is False  # never answered


def test_topology() -> None:
    e = {"type": "topology", "edges": [[4, 5], [3, 2], [4, 3]], "pinned": [2]}  # any order, any direction
    acts = [{"at_s": 0.0, "do": "set_topology", "edges": [[2, 3], [3, 4], [4, 5]], "pinned": [2]}]
    full = [(-3.0, [(2, 3), (2, 4), (2, 5), (3, 4), (3, 5), (4, 5)], [2, 3, 4, 5])]
    applied = Recording(topologies=[*full, (0.1, [(4, 3), (2, 3), (5, 4)], [2])],
                        commands=[CommandSent(0.0, "set-topology", True)], end_s=20)
    refused = Recording(topologies=full, commands=[CommandSent(0.0, "set-topology", False, "refused")],
                        end_s=20)
    assert _one(e, applied, actions=acts) is True  # edge order and direction do not matter
    assert _one(e, refused, actions=acts) is False
    assert _one(e, refused, now=3.0, final=False, actions=acts) is None


def test_evaluate_all_keeps_the_matrix_order() -> None:
    d = _drill([{"type": "command_ok"}, {"type": "decision_absent", "kind": "isolate"}], _CMDS)
    vs = evaluate_all(d, Recording(end_s=1.0), 1.0, final=True)
    assert [v.type for v in vs] == ["command_ok", "decision_absent"]
    assert [v.to_dict()["passed"] for v in vs] == [False, True]
