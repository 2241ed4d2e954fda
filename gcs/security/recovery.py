"""Recovery rules of the schema: mode facts, link loss and return, the staged rejoin, the leader's return.

Rules 1 and 2 of :mod:`.schema`'s module doc, one function per transition; each changes the
:class:`~.state.SchemaState` and returns its :class:`Decision`. :func:`left_guided` and
:func:`short_loss` are the evidence tests the tick's follower pass calls.
"""

from __future__ import annotations

import math

from protocol.ardupilot import PlaneMode

from .state import SchemaState
from .types import (
    Action,
    CommandMode,
    Decision,
    DecisionKind,
    Reset,
    ResyncReference,
    Status,
    UseVirtualLeader,
    VehicleObs,
)

__all__ = [
    "leader_rule",
    "left_guided",
    "link_lost",
    "link_restored",
    "mode_change",
    "rejoin",
    "rejoin_complete",
    "rejoin_timeout",
    "restore_leader",
    "short_loss",
    "start_rejoin",
]

_K = DecisionKind


def _mode_name(mode: int | None) -> str:
    if mode is None:
        return "unknown"
    try:
        return PlaneMode(mode).name
    except ValueError:
        return f"mode {mode}"


def left_guided(ss: SchemaState, t: float, k: int, o: VehicleObs) -> bool:
    """Follower ``k`` (link up) is reported out of GUIDED by a HEARTBEAT that is evidence: newer
    than the last loss of its link and not within ``mode_grace_s`` of our own mode command."""
    if o.mode is None or o.mode == ss.config.reacquire_mode:
        return False
    t_hb = t - o.mode_age_s
    if t_hb <= ss.lost_at[k]:
        return False
    cmd = ss.commanded.get(ss.followers[k])
    return not (cmd is not None and cmd[0] == ss.config.reacquire_mode
                and t - cmd[1] < ss.config.mode_grace_s)


def short_loss(ss: SchemaState, t: float, k: int, o: VehicleObs, up_s: float) -> bool:
    """A LOST follower whose link is back (for ``restore_after_s``) resumes at once when it is
    still in GUIDED (a HEARTBEAT since the loss says so, or the loss is shorter than its
    GUID_TIMEOUT minus 0.5 s), healthy and within ``resume_radius_m`` of its slot. Not twice
    within ``rejoin_after_s``: a flapping link then waits like a long loss."""
    cfg = ss.config
    if up_s < cfg.restore_after_s or t - ss.restored_at[k] < cfg.rejoin_after_s:
        return False
    if not o.healthy or math.hypot(*o.error_m) > cfg.resume_radius_m:
        return False
    fresh = t - o.mode_age_s > ss.lost_at[k]
    if fresh:
        return o.mode == cfg.reacquire_mode
    down_s = t - ss.lost_at[k]
    return o.mode == cfg.reacquire_mode and down_s < cfg.guid_timeout_s - 0.5


def leader_rule(ss: SchemaState, t: float, o: VehicleObs | None) -> Decision | None:
    """Leader: link down -> ``leader_lost`` + ``UseVirtualLeader(True)`` (once); out of GUIDED with
    its link up -> ``mode_change`` + ``UseVirtualLeader(True)`` (not fought); back (link up for
    ``rejoin_after_s``, or back in GUIDED after a mode change) -> ``leader_restored``: command it
    to GUIDED (it fell to LOITER by GUID_TIMEOUT), re-initialise its observer from its measurement,
    move the reference's phase to where it is and hand the followers back over ``handback_s``.
    The graph does not change (node 0 cannot leave it)."""
    cfg = ss.config
    sid = cfg.leader_sysid
    up = o is not None and o.link_up
    if not up:
        ss.leader_up_since = None
        if ss.virtual_leader and ss.leader_why == "lost":
            return None
        was_parked = ss.virtual_leader
        if not was_parked:
            ss.lead_lost_at = t - (o.link_age_s if o is not None else 0.0)
        ss.virtual_leader, ss.leader_why = True, "lost"
        age = "no observation" if o is None else f"last valid message {o.link_age_s:.2f} s ago"
        return ss.note(
            t, _K.LEADER_LOST, sid,
            f"leader {sid}: link down ({age}); node 0 cannot leave the graph: "
            "followers pinned to the reference trajectory (virtual leader)",
            () if was_parked else (UseVirtualLeader(True),), change=True,
        )
    assert o is not None
    if ss.leader_up_since is None:
        ss.leader_up_since = t
    fresh = t - o.mode_age_s > ss.lead_lost_at
    guided = o.mode == cfg.reacquire_mode
    cmd = ss.commanded.get(sid)
    in_grace = cmd is not None and t - cmd[1] < cfg.mode_grace_s
    if not ss.virtual_leader:
        if fresh and o.mode is not None and not guided and not in_grace:
            ss.virtual_leader, ss.leader_why = True, "parked"
            return ss.note(
                t, _K.MODE_CHANGE, sid,
                f"leader {sid}: {_mode_words(ss, sid, o)} while its link is up; not fought: "
                "followers pinned to the reference trajectory (virtual leader)",
                (UseVirtualLeader(True),), change=True, detail=_mode_detail(ss, sid, o))
        return None
    if ss.leader_why == "parked":
        if not (fresh and guided):
            return None
        return restore_leader(ss, t, "back in GUIDED (not by this ground station)", command=False)
    if t - ss.leader_up_since < cfg.rejoin_after_s:
        return None
    return restore_leader(
        ss, t, f"link up for {t - ss.leader_up_since:.2f} s (>= rejoin_after_s {cfg.rejoin_after_s:g}); "
        "commanded to GUIDED", command=True)


def restore_leader(ss: SchemaState, t: float, why: str, command: bool) -> Decision:
    cfg = ss.config
    sid = cfg.leader_sysid
    cmd_mode: tuple[Action, ...] = ()
    if command:
        cmd_mode = (CommandMode(sid, cfg.reacquire_mode),)
        ss.commanded[sid] = (cfg.reacquire_mode, t)
    ss.virtual_leader, ss.leader_why = False, None
    ss.quiet_until = max(ss.quiet_until, t + cfg.handback_s + cfg.ace_window_s)
    return ss.note(
        t, _K.LEADER_RESTORED, sid,
        f"leader {sid}: {why}; its observer restarts from its measurement, the reference phase moves "
        f"to where it is and the followers are handed back to it over {cfg.handback_s:g} s",
        (*cmd_mode, Reset(sid), ResyncReference(cfg.handback_s), UseVirtualLeader(False)),
        change=True,
    )


def _mode_words(ss: SchemaState, sid: int, o: VehicleObs) -> str:
    name = _mode_name(o.mode)
    cmd = ss.commanded.get(sid)
    if cmd is not None and cmd[0] == o.mode:
        who = "commanded by this ground station"
    else:
        who = "not commanded by this ground station (an operator or the vehicle itself)"
    fs = "; the vehicle reports a failsafe" if o.failsafe else ""
    return f"left GUIDED for {name} (mode {o.mode}, {who}{fs})"


def _mode_detail(ss: SchemaState, sid: int, o: VehicleObs) -> dict[str, str | int | float | bool | None]:
    cmd = ss.commanded.get(sid)
    return {"mode": o.mode, "mode_name": _mode_name(o.mode),
            "commanded": cmd is not None and cmd[0] == o.mode, "failsafe": o.failsafe}


def link_lost(ss: SchemaState, t: float, k: int, o: VehicleObs | None) -> Decision:
    """An ACTIVE (or REJOINING) follower's link is down: LOST, removed from the graph, the rest
    rewired."""
    sid = ss.followers[k]
    age = "no observation" if o is None else f"last valid message {o.link_age_s:.2f} s ago"
    ss.lost_at[k] = t - (o.link_age_s if o is not None and math.isfinite(o.link_age_s) else 0.0)
    was = ss.status[k]
    ss.status[k] = Status.LOST
    return ss.regraph(t, _K.LINK_LOST, sid,
                         f"follower {sid} (node {k + 1}, was {was.value}): link down ({age})", ())


def mode_change(ss: SchemaState, t: float, k: int, o: VehicleObs) -> Decision:
    """A follower in the graph left GUIDED while its link is up: PARKED, out of the graph, not
    fought (no mode command); an operator ``rejoin`` brings it back."""
    sid = ss.followers[k]
    ss.status[k] = Status.PARKED
    return ss.regraph(
        t, _K.MODE_CHANGE, sid,
        f"follower {sid} (node {k + 1}): {_mode_words(ss, sid, o)} while its link is up (last valid "
        f"message {o.link_age_s:.2f} s ago); parked, not fought (gcs cmd rejoin {sid} brings it back)",
        (), detail=_mode_detail(ss, sid, o))


def link_restored(ss: SchemaState, t: float, k: int, o: VehicleObs) -> Decision:
    """A short loss: the follower is back in GUIDED near its slot -> ACTIVE at once, observers
    restarted from its measurement, no mode command (module doc, rule 2)."""
    sid = ss.followers[k]
    ss.status[k] = Status.ACTIVE
    ss.exclude_until[k] = t + ss.config.ace_window_s
    ss.restored_at[k] = t
    return ss.regraph(
        t, _K.LINK_RESTORED, sid,
        f"follower {sid} (node {k + 1}): link back after {t - ss.lost_at[k]:.2f} s, still in GUIDED "
        f"and {math.hypot(*o.error_m):.2f} m from its slot (<= resume_radius_m "
        f"{ss.config.resume_radius_m:g}): resumes at once, no mode command",
        (Reset(sid),))


def rejoin(ss: SchemaState, t: float, k: int) -> Decision:
    """A LOST follower's link has been up for ``rejoin_after_s`` (and it is not back in GUIDED near
    its slot): REJOINING, pinned to the leader only; it loitered by its own GUID_TIMEOUT
    failsafe, so the decision commands it back to ``reacquire_mode`` and asks the service to
    re-initialise its observers from its measured state (``Reset``)."""
    sid = ss.followers[k]
    since = ss.up_since[k]
    assert since is not None
    return start_rejoin(
        ss, t, k, _K.REJOIN,
        f"follower {sid} (node {k + 1}): link up for {t - since:.2f} s "
        f"(>= rejoin_after_s {ss.config.rejoin_after_s:g}); staged: pinned to the leader only "
        f"until within {ss.config.rejoin_radius_m:g} m of its slot")


def start_rejoin(ss: SchemaState, t: float, k: int, kind: DecisionKind, reason: str) -> Decision:
    sid = ss.followers[k]
    ss.status[k] = Status.REJOINING
    ss.near_since[k] = None
    ss.rejoin_at[k] = t
    ss.commanded[sid] = (ss.config.reacquire_mode, t)
    return ss.regraph(t, kind, sid, reason, (CommandMode(sid, ss.config.reacquire_mode), Reset(sid)))


def rejoin_timeout(ss: SchemaState, t: float, k: int) -> Decision:
    """A REJOINING follower still not near its slot after ``rejoin_timeout_s``: it is not
    converging (a fault, not a recovery): ISOLATED, commanded to ``isolate_mode``."""
    cfg = ss.config
    return ss.isolate(
        t, k, _K.ISOLATE,
        f"follower {ss.followers[k]} (node {k + 1}): rejoining for {t - ss.rejoin_at[k]:.1f} s without "
        f"coming within {cfg.rejoin_radius_m:g} m of its slot (> rejoin_timeout_s "
        f"{cfg.rejoin_timeout_s:g}): not converging; isolated, ")


def rejoin_complete(ss: SchemaState, t: float, k: int) -> Decision:
    """A REJOINING follower has been within ``rejoin_radius_m`` for ``rejoin_settle_s``: ACTIVE,
    in the graph; out of the ACE rule for ``ace_window_s`` (its entries hold the approach)."""
    cfg = ss.config
    sid = ss.followers[k]
    ss.status[k] = Status.ACTIVE
    ss.exclude_until[k] = t + cfg.ace_window_s
    took = t - ss.rejoin_at[k]
    return ss.regraph(
        t, _K.REJOIN_COMPLETE, sid,
        f"follower {sid} (node {k + 1}): within {cfg.rejoin_radius_m:g} m of its slot for "
        f"{cfg.rejoin_settle_s:g} s, {took:.1f} s after its rejoin started: back in the graph, out of "
        f"the ACE rule for {cfg.ace_window_s:g} s (its window holds the approach)", (),
        detail={"convergence_s": round(took, 3)})
