"""Rule 0 of the schema: the common-mode outage (a stall of the ground station or of the whole fleet).

While it lasts no other rule runs and the graph and statuses are held; see the module doc of
:mod:`.schema`.
"""

from __future__ import annotations

import math

from .state import IN_GRAPH, SchemaState
from .types import Action, Decision, DecisionKind, Reset, ResyncReference, TickObs

__all__ = ["outage_rule"]

_K = DecisionKind


def outage_rule(ss: SchemaState, t: float, obs: TickObs) -> Decision | None:
    """Common-mode outage (module doc, rule 0). Starts on a stall of the service (``gap_s`` over
    ``stall_gap_s``) or of the fleet (a link goes down while every link that was up at the last
    tick has been silent for ``fleet_silence_s``); ends when every link that was up at its start
    is up again and the ticks are on time, for ``outage_settle_s`` (one ``common_mode_outage``
    decision, with its source and its length up to the first good tick), or after
    ``common_mode_max_s`` (the decision says ``fallback``; then the per-link rules judge)."""
    cfg = ss.config
    veh = obs.vehicles
    up_now = frozenset(s for s, o in veh.items() if o.link_up and s in ss.all_sysids)
    prev_up, ss.prev_up = ss.prev_up, up_now
    o_ = ss.outage
    if o_ is None:
        source: str | None = None
        if obs.gap_s > cfg.stall_gap_s:
            source, start = "gcs", t - obs.gap_s
        elif len(prev_up) >= 2 and not prev_up <= up_now:
            ages = [veh[s].link_age_s if s in veh else math.inf for s in prev_up]
            if min(ages) >= cfg.fleet_silence_s:
                source, start = "fleet", t - min(ages)
        if source is None:
            return None
        members = prev_up if source == "fleet" else (prev_up or up_now)
        ss.outage = o_ = (source, start, frozenset(members))
        ss.outage_ok_since = None
        return None  # the tick that found it: nothing is judged
    source, start, members = o_
    fallback = False
    if members <= up_now and obs.gap_s <= cfg.stall_gap_s:
        # every link back and the tick on time: over once that has held for outage_settle_s (a
        # resumed process catching up on its backlog stalls again at once: the same outage)
        ok = ss.outage_ok_since
        if ok is None:
            ss.outage_ok_since = ok = t
        if t - ok < cfg.outage_settle_s - 1e-9:  # (tick times are sums of floats)
            return None
        length = ok - start
    else:
        ss.outage_ok_since = None
        length = t - start
        if length <= cfg.common_mode_max_s:
            return None  # still out: nothing is judged
        fallback = True
    ss.outage = None
    ss.outage_ok_since = None
    ss.quiet_until = max(ss.quiet_until, t + cfg.ace_window_s)
    what = ("the ground station's own tick stalled" if source == "gcs"
            else f"every link ({len(members)}) silent at once")
    if fallback:
        down = sorted(members - up_now)
        reason = (f"common-mode outage ({source}): {what}; {length:.2f} s without {down} "
                  f"(> common_mode_max_s {cfg.common_mode_max_s:g}): per-link handling from now on")
    else:
        reason = (f"common-mode outage ({source}): {what}; over after {length:.2f} s: graph and "
                  "setpoints held, no topology decision")
    # a stalled fleet froze while the observers and reference models predicted on with the last
    # input (measured: the far follower drifted 5 m over the next 4 s): restart them from the
    # measurements, and put the reference back on the leader
    actions: tuple[Action, ...] = ()
    if source == "fleet" and not fallback:
        flown = [s for k, s in enumerate(ss.followers) if ss.status[k] in IN_GRAPH]
        actions = tuple(Reset(s) for s in ((cfg.leader_sysid, *flown) if not ss.virtual_leader
                                           else flown))
        if not ss.virtual_leader:
            actions = (*actions, ResyncReference(0.0))
    return ss.note(t, _K.COMMON_MODE_OUTAGE, None, reason, actions, change=True,
                      detail={"source": source, "length_s": round(length, 4), "fallback": fallback,
                              "vehicles": len(members)})
