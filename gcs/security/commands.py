"""Operator commands and gain reports of the schema: checked input, then one decision each.

:class:`~.schema.SecuritySchema`'s ``set_topology``, ``isolate``, ``rejoin``, ``gain_updated`` and
``gain_failed`` call these; a bad argument raises :class:`SecurityCommandError` (or
:class:`SecurityInputError` for the time) before anything changes.
"""

from __future__ import annotations

from gcs.control.topology import Topology, TopologyError, preset

from .checks import check_interval
from .recovery import restore_leader, start_rejoin
from .state import SchemaState
from .types import Decision, DecisionKind, SecurityCommandError, Status

__all__ = ["cmd_isolate", "cmd_rejoin", "cmd_set_topology", "report_gain_failed", "report_gain_updated"]

_K = DecisionKind


def cmd_set_topology(ss: SchemaState, t_s: float, topology: Topology | str) -> Decision:
    """Operator: a new base graph (a :class:`Topology` over all followers, valid, nothing isolated,
    or a preset name); the removed followers stay removed (rewired out of it)."""
    t = ss.check_time(t_s)
    n = ss.config.n
    if isinstance(topology, str):
        try:
            new = preset(topology, n)
        except TopologyError as exc:
            raise SecurityCommandError(f"topology: {exc}") from exc
    elif isinstance(topology, Topology):
        new = topology
        if new.n != n:
            raise SecurityCommandError(f"topology: has {new.n} followers, the formation has {n}")
        if new.isolated:
            raise SecurityCommandError(
                f"topology: a base graph lists every follower; isolated {sorted(new.isolated)} given "
                "(use isolate)"
            )
        try:
            new.validate()
        except TopologyError as exc:
            raise SecurityCommandError(f"topology: {exc}") from exc
    else:
        raise SecurityCommandError(
            f"topology: expected a Topology or a preset name, got {type(topology).__name__}"
        )
    ss.commit_time(t)
    old = ss.base
    ss.base = new
    return ss.regraph(t, _K.SET_TOPOLOGY, None, f"operator: base {old.name!r} -> {new.name!r}", ())


def cmd_isolate(ss: SchemaState, t_s: float, sysid: int) -> Decision:
    """Operator: isolate follower ``sysid`` (ACTIVE or LOST; it stays out until ``rejoin``)."""
    t = ss.check_time(t_s)
    k = ss.follower_index(sysid, "isolate")
    st = ss.status[k]
    if st is Status.ISOLATED:
        raise SecurityCommandError(f"isolate: follower {sysid} is already isolated")
    ss.commit_time(t)
    return ss.isolate(t, k, _K.OPERATOR_ISOLATE,
                      f"operator: isolate follower {sysid} (node {k + 1}, was {st.value}); ")


def cmd_rejoin(ss: SchemaState, t_s: float, sysid: int) -> Decision:
    """Operator: bring an ISOLATED, PARKED (or a LOST, skipping the wait) follower back; its link
    must be up (whatever its mode: this is the operator taking it back). Carries
    ``CommandMode(reacquire_mode)`` and ``Reset`` and starts a staged rejoin (REJOINING)."""
    t = ss.check_time(t_s)
    if sysid == ss.config.leader_sysid and not isinstance(sysid, bool):
        return _operator_leader_back(ss, t)
    k = ss.follower_index(sysid, "rejoin")
    st = ss.status[k]
    if st is Status.ACTIVE or st is Status.REJOINING:
        raise SecurityCommandError(f"rejoin: follower {sysid} is already {st.value}")
    if ss.up_since[k] is None:
        raise SecurityCommandError(
            f"rejoin: follower {sysid}'s link is down; it can rejoin once its link is back"
        )
    ss.commit_time(t)
    return start_rejoin(
        ss, t, k, _K.OPERATOR_REJOIN,
        f"operator: rejoin follower {sysid} (node {k + 1}, was {st.value}), commanded to GUIDED; "
        f"staged: pinned to the leader only until within {ss.config.rejoin_radius_m:g} m of its slot")


def _operator_leader_back(ss: SchemaState, t: float) -> Decision:
    """Operator ``rejoin`` of the leader while the followers fly the reference (it was lost, or
    left GUIDED): its link must be up; ``leader_restored`` at once, GUIDED commanded."""
    sid = ss.config.leader_sysid
    if not ss.virtual_leader:
        raise SecurityCommandError(f"rejoin: the leader {sid} is in the formation already")
    if ss.leader_up_since is None:
        raise SecurityCommandError(
            f"rejoin: the leader {sid}'s link is down; it can rejoin once it is back")
    ss.commit_time(t)
    return restore_leader(ss, t, "operator: rejoin; commanded to GUIDED", command=True)


# ------------------------------------------------------------------------------- gain reports
def report_gain_updated(ss: SchemaState, t_s: float, lam_lo: float, lam_hi: float) -> Decision:
    """The service installed an optimal gain certifying ``[lam_lo, lam_hi]``. If that does not
    cover the current graph (the graph changed again meanwhile) and no pending request does, the
    decision asks for a new re-synthesis."""
    t = ss.check_time(t_s)
    lo, hi = check_interval(lam_lo, lam_hi)
    ss.commit_time(t)
    old = ss.interval
    ss.interval = (lo, hi)
    p = ss.pending
    if p is not None and lo <= p[0] and p[1] <= hi:
        ss.pending = None
    return ss.regraph(
        t, _K.GAIN_UPDATED, None,
        f"gain installed: certified interval [{old[0]:.4g}, {old[1]:.4g}] -> [{lo:.4g}, {hi:.4g}]", (),
        change=True,
    )


def report_gain_failed(ss: SchemaState, t_s: float, reason: str) -> Decision:
    """The requested synthesis failed; the old gain (and interval) stays, the request is dropped."""
    t = ss.check_time(t_s)
    if not isinstance(reason, str) or not reason.strip():
        raise SecurityCommandError("gain_failed: reason must be a non-empty string")
    ss.commit_time(t)
    p = ss.pending
    ss.pending = None
    req = f"[{p[0]:.4g}, {p[1]:.4g}]" if p else "none pending"
    return ss.note(
        t, _K.GAIN_FAILED, None,
        f"re-synthesis {req} failed ({reason.strip()}); keeping the gain certified on "
        f"[{ss.interval[0]:.4g}, {ss.interval[1]:.4g}]", (), change=False,
    )
