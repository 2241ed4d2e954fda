"""Pure evaluation of a recorded drill against its expectations (numpy only, no I/O, no clock).

A :class:`Recording` is what the harness saw from outside, every time in s from the drill's start
(t = 0: its first action; negative: the settle phase): per follower the formation error measured on
the forwarding port (its LOCAL_POSITION_NED against the slot the service publishes on
``state/<sysid>``), the service's own published error (the cross-check), the HEARTBEAT modes, the
published statuses and topologies, the decision events and the replies to commands.

:func:`evaluate` judges one expectation at time ``now_s`` (the recording's end when ``final``):
``passed`` True/False once decided, None while it can still go either way. The harness stops
observing once every expectation is decided.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.drills.matrix import (
    CommandOk,
    DecisionAbsent,
    DecisionOccurs,
    Drill,
    ErrorMax,
    Expectation,
    FinalMode,
    ModeAbsent,
    Recovery,
    StatusAbsent,
    TopologyIs,
)

__all__ = ["STAMP_TOLERANCE_S", "DecisionSeen", "Recording", "Verdict", "evaluate", "evaluate_all"]

#: A decision is dated by the service's stamp, its tick's time (a 20 ms grid at 50 Hz) mapped with the
#: least-delayed offset: one taken on a command sent at t = 0 can be stamped up to a tick earlier. A
#: decision window opens this much before its ``from_s``, s.
STAMP_TOLERANCE_S = 0.1


@dataclass(frozen=True)
class DecisionSeen:
    """A decision (or service) event as it arrived: ``t_s`` from the drill's start."""

    t_s: float
    kind: str
    sysid: int | None
    reason: str = ""


@dataclass(frozen=True)
class CommandSent:
    t_s: float
    label: str
    ok: bool
    error: str | None = None


@dataclass
class Recording:
    """What the harness saw of one drill (times: s from the drill's start)."""

    #: per follower: (t_s, error_m) measured on the forwarding port against the published slot
    errors: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    #: per follower: (t_s, |error_m|) as the service publishes it (the cross-check)
    service_errors: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    modes: dict[int, list[tuple[float, str]]] = field(default_factory=dict)
    statuses: dict[int, list[tuple[float, str]]] = field(default_factory=dict)
    decisions: list[DecisionSeen] = field(default_factory=list)
    topologies: list[tuple[float, list[tuple[int, int]], list[int]]] = field(default_factory=list)
    commands: list[CommandSent] = field(default_factory=list)
    #: commands still waiting for their reply
    commands_pending: int = 0
    end_s: float = 0.0


@dataclass(frozen=True)
class Verdict:
    """One expectation judged: ``passed`` None = not decided yet; ``measured`` and ``bound`` in
    the expectation's unit (``unit``), ``detail`` one line for the report."""

    type: str
    passed: bool | None
    measured: Any
    bound: Any
    unit: str
    detail: str
    why: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type, "passed": self.passed, "measured": _json(self.measured),
                "bound": _json(self.bound), "unit": self.unit, "detail": self.detail, "why": self.why}


def _json(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _json(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json(x) for x in v]
    return v


def _end(to_s: float | None, rec: Recording) -> float:
    return rec.end_s if to_s is None else to_s


def _closed(to_s: float | None, now_s: float, final: bool) -> bool:
    return final or (to_s is not None and now_s > to_s)


def _window_txt(from_s: float, to_s: float | None) -> str:
    return f"t in [{from_s:g}, {'end' if to_s is None else f'{to_s:g}'}] s"


def _matches(d: DecisionSeen, kind: str, sysid: int | None, lo: float, hi: float) -> bool:
    return d.kind == kind and (sysid is None or d.sysid == sysid) and lo - STAMP_TOLERANCE_S <= d.t_s <= hi


def evaluate(e: Expectation, drill: Drill, rec: Recording, now_s: float, final: bool = False) -> Verdict:
    """Judge ``e`` on ``rec`` as seen up to ``now_s`` (``final``: the observation is over)."""
    if isinstance(e, DecisionOccurs | DecisionAbsent):
        hi = min(now_s, _end(e.to_s, rec))
        hits = [d for d in rec.decisions if _matches(d, e.kind, e.sysid, e.from_s, hi)]
        label = f"{e.kind}" + (f" for {e.sysid}" if e.sysid is not None else "")
        closed = _closed(e.to_s, now_s, final)
        first = hits[0].t_s if hits else None
        if isinstance(e, DecisionOccurs):
            passed: bool | None = True if hits else (False if closed else None)
            detail = (f"{label} at t = {first:.2f} s" if first is not None else f"no {label}") + \
                f" ({_window_txt(e.from_s, e.to_s)})"
            return Verdict(e.type, passed, first, "occurs", "s", detail, e.why)
        passed = False if hits else (True if closed else None)
        detail = (f"{len(hits)} x {label}, first at t = {first:.2f} s: {hits[0].reason[:160]}" if hits
                  else f"no {label}") + f" ({_window_txt(e.from_s, e.to_s)})"
        return Verdict(e.type, passed, len(hits), 0, "events", detail, e.why)
    if isinstance(e, ErrorMax):
        hi = min(now_s, _end(e.to_s, rec))
        worst, who, at = _worst(rec, drill.select(e.sysids), e.from_s, hi)
        closed = _closed(e.to_s, now_s, final)
        passed = False if worst > e.max_m else (True if closed else None)
        if not math.isfinite(worst) and closed:
            passed, detail = False, f"no error samples in {_window_txt(e.from_s, e.to_s)}"
        else:
            detail = (f"max {worst:.2f} m (sysid {who} at t = {at:.2f} s)" if who is not None
                      else "no samples yet") + f", {_window_txt(e.from_s, e.to_s)}"
        return Verdict(e.type, passed, worst, e.max_m, "m", detail, e.why)
    if isinstance(e, Recovery):
        return _recovery(e, drill, rec, now_s, final)
    if isinstance(e, FinalMode):
        return _final_mode(e, drill, rec, now_s, final)
    if isinstance(e, ModeAbsent):
        hi = min(now_s, _end(e.to_s, rec))
        in_mode: list[tuple[float, int]] = []
        for s in drill.select(e.sysids):
            hist = rec.modes.get(s, [])
            for k, (t, m) in enumerate(hist):
                t_next = hist[k + 1][0] if k + 1 < len(hist) else math.inf
                if m == e.mode and t <= hi and t_next >= e.from_s:  # in the mode at some time of the window
                    in_mode.append((max(t, e.from_s), s))
        in_mode.sort()
        closed = _closed(e.to_s, now_s, final)
        passed = False if in_mode else (True if closed else None)
        first_txt = (f"sysid {in_mode[0][1]} in {e.mode} at t = {in_mode[0][0]:.2f} s" if in_mode
                 else f"nobody in {e.mode}")
        detail = f"{first_txt}, {_window_txt(e.from_s, e.to_s)}"
        return Verdict(e.type, passed, sorted({b[1] for b in in_mode}), [], "sysids", detail, e.why)
    if isinstance(e, StatusAbsent):
        hi = min(now_s, _end(e.to_s, rec))
        bad = [(t, s, st) for s in drill.select(e.sysids) for t, st in rec.statuses.get(s, [])
               if e.from_s <= t <= hi and st in e.status]
        bad.sort()
        closed = _closed(e.to_s, now_s, final)
        passed = False if bad else (True if closed else None)
        detail = (f"sysid {bad[0][1]} {bad[0][2]} at t = {bad[0][0]:.2f} s ({len({b[1] for b in bad})} "
                  "vehicles)" if bad else f"none {'/'.join(e.status)}") + f", {_window_txt(e.from_s, e.to_s)}"
        return Verdict(e.type, passed, sorted({b[1] for b in bad}), [], "sysids", detail, e.why)
    if isinstance(e, CommandOk):
        refused = [c for c in rec.commands if not c.ok]
        n_cmd = sum(1 for a in drill.actions if a.do in ("isolate", "rejoin", "set_topology"))
        done = len(rec.commands) >= n_cmd and rec.commands_pending == 0
        passed = False if refused else (True if done else (False if final else None))
        detail = (f"{refused[0].label} refused: {(refused[0].error or '')[:200]}" if refused
                  else f"{len(rec.commands)}/{n_cmd} commands accepted")
        return Verdict(e.type, passed, len(rec.commands) - len(refused), n_cmd, "commands", detail, e.why)
    if isinstance(e, TopologyIs):
        return _topology(e, drill, rec, now_s, final)
    raise TypeError(f"unknown expectation {type(e).__name__}")  # pragma: no cover


def _worst(rec: Recording, sysids: Sequence[int], lo: float, hi: float) -> tuple[float, int | None, float]:
    worst, who, at = -math.inf, None, math.nan
    for s in sysids:
        t, err = rec.errors.get(s, (np.empty(0), np.empty(0)))
        sel = (t >= lo) & (t <= hi) & np.isfinite(err)
        if sel.any():
            k = int(np.argmax(np.where(sel, err, -np.inf)))
            if err[k] > worst:
                worst, who, at = float(err[k]), s, float(t[k])
    return worst, who, at


def _recovery(e: Recovery, drill: Drill, rec: Recording, now_s: float, final: bool) -> Verdict:
    """First time in [from_s, by_s] from which every listed follower stays within ``within_m`` for
    ``hold_s`` (a follower without samples in that span does not count as within)."""
    sysids = drill.select(e.sysids)
    series = [rec.errors.get(s, (np.empty(0), np.empty(0))) for s in sysids]
    # the worst error over the listed followers on one time grid (their samples merged)
    ts = np.unique(np.concatenate([t for t, _ in series])) if series else np.empty(0)
    ts = ts[(ts >= e.from_s) & (ts <= now_s)]
    if ts.size:
        worst = np.full(ts.size, -np.inf)
        for t, err in series:
            if t.size == 0:
                worst[:] = np.inf
                continue
            idx = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, t.size - 1)
            stale = ts - t[idx] > 0.5  # no sample for 0.5 s: not known to be within
            val = np.where(stale | (t[idx] > ts), np.inf, err[idx])
            worst = np.maximum(worst, np.nan_to_num(val, nan=np.inf))
        ok = worst <= e.within_m
        start = None
        run_from = None
        for k in range(ts.size):
            if ok[k]:
                if run_from is None:
                    run_from = ts[k]
                if ts[k] - run_from >= e.hold_s and run_from <= e.by_s:
                    start = float(run_from)
                    break
                if run_from > e.by_s:
                    break
            else:
                run_from = None
                if ts[k] > e.by_s:
                    break
    else:
        start = None
    last = None
    if ts.size:
        last = float(worst[-1]) if math.isfinite(worst[-1]) else None
    if start is not None:
        return Verdict(e.type, True, start, e.by_s, "s",
                       f"all within {e.within_m:g} m from t = {start:.2f} s (held {e.hold_s:g} s)", e.why)
    decided = final or now_s > e.by_s + e.hold_s
    detail = (f"not within {e.within_m:g} m for {e.hold_s:g} s by t = {e.by_s:g} s"
              + (f" (worst now {last:.1f} m)" if last is not None else ""))
    return Verdict(e.type, False if decided else None, None, e.by_s, "s", detail, e.why)


def _final_mode(e: FinalMode, drill: Drill, rec: Recording, now_s: float, final: bool) -> Verdict:
    sysids = drill.select(e.sysids)
    last: dict[int, str] = {}
    since: dict[int, float] = {}
    for s in sysids:
        hist = [(t, m) for t, m in rec.modes.get(s, []) if t <= now_s]
        if not hist:
            continue
        last[s] = hist[-1][1]
        k = len(hist) - 1
        while k > 0 and hist[k - 1][1] == hist[-1][1]:
            k -= 1
        since[s] = hist[k][0]
    wrong = {s: last.get(s, "unknown") for s in sysids if last.get(s) != e.mode}
    held = all(now_s - max(since[s], e.from_s) >= e.hold_s for s in sysids if s in since) \
        and now_s >= e.from_s + e.hold_s
    if not wrong and held:
        passed: bool | None = True
    elif final:
        passed = not (wrong or now_s < e.from_s)
    else:
        passed = None
    detail = (f"all {len(sysids)} in {e.mode}" if not wrong
              else ", ".join(f"{s}: {m}" for s, m in sorted(wrong.items())) + f" (expected {e.mode})")
    measured = {str(s): m for s, m in sorted(last.items())}
    return Verdict(e.type, passed, measured, e.mode, "mode", detail, e.why)


def _topology(e: TopologyIs, drill: Drill, rec: Recording, now_s: float, final: bool) -> Verdict:
    want_e = sorted(tuple(sorted(x)) for x in e.edges)
    want_p = sorted(e.pinned)
    t_cmd = max((c.t_s for c in rec.commands), default=0.0)
    seen = [(t, sorted(tuple(sorted(x)) for x in ed), sorted(p)) for t, ed, p in rec.topologies
            if t_cmd <= t <= now_s]
    hit = next((t for t, ed, p in seen if ed == want_e and p == want_p), None)
    last = seen[-1] if seen else None
    measured = {"edges": [list(x) for x in last[1]], "pinned": last[2]} if last else None
    if hit is not None:
        return Verdict(e.type, True, measured, {"edges": want_e, "pinned": want_p}, "graph",
                       f"applied at t = {hit:.2f} s", e.why)
    detail = ("published " + (f"edges {last[1]} pinned {last[2]}" if last else "no topology")
              + f" (expected edges {want_e}, pinned {want_p})")
    return Verdict(e.type, False if final else None, measured, {"edges": want_e, "pinned": want_p},
                   "graph", detail, e.why)


def evaluate_all(drill: Drill, rec: Recording, now_s: float, final: bool = False) -> list[Verdict]:
    return [evaluate(e, drill, rec, now_s, final) for e in drill.expect]
