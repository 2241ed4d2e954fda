"""The Fig. 15 formation security schema as a pure state machine.

:class:`SecuritySchema` is called once per control tick with a :class:`TickObs` and returns the
decisions of that tick (usually none); operator commands and gain reports are methods that return
their decision. Time is whatever the caller passes as ``t_s`` (non-decreasing); nothing here reads
a clock, sleeps or does I/O. The service carries out each decision's actions in order.

Rules, evaluated in this order within a tick (each one documented on its method):

0. common-mode outage (:meth:`_outage_rule`): a stall of the service itself (``TickObs.gap_s`` over
   ``stall_gap_s``) or of the fleet (a link goes down while every link that was up has been silent
   for ``fleet_silence_s``) freezes everything: no rule runs, the graph and statuses are held, until
   every link that was up is up again; then ONE ``common_mode_outage`` decision with its ``source``
   ("gcs" or "fleet") and ``length_s``. Longer than ``common_mode_max_s`` (the vehicles are
   loitering by their GUID_TIMEOUT by then) it ends with ``fallback`` and the rules below judge
   each link on its own.
1. leader (:meth:`_leader`): the leader cannot leave the graph; its link down (or out of GUIDED
   with its link up: ``mode_change``) -> ``UseVirtualLeader(True)``: the followers fly the
   reference; back -> ``leader_restored``: GUIDED, ``Reset``, ``ResyncReference``, virtual off.
2. followers: an ACTIVE or REJOINING follower whose link is down -> ``link_lost`` (LOST, removed,
   graph rewired); one that leaves GUIDED while its link is up -> ``mode_change`` (PARKED, removed,
   not fought). A LOST follower whose link is back while it is still in GUIDED and within
   ``resume_radius_m`` -> ``link_restored`` (ACTIVE at once, no mode command); otherwise, link up
   for ``rejoin_after_s`` -> ``rejoin`` (REJOINING: ``CommandMode(reacquire_mode)``, ``Reset``,
   pinned to the leader only, no neighbour hears it) and, once within ``rejoin_radius_m`` for
   ``rejoin_settle_s`` -> ``rejoin_complete`` (ACTIVE, back in the graph); still not there after
   ``rejoin_timeout_s`` -> ``isolate`` (not converging). Several in one tick: one
   decision each, in ascending follower order (each one's ``after`` is the next one's ``before``).
3. ACE (only when no decision was made this tick, ``arm_after_s`` after the first call,
   ``ace_holdoff_s`` after the last change, and the ACE over the threshold for ``ace_persist_s``):
   a follower that completed a rejoin or was reset less than ``ace_window_s`` ago is left out (its
   window holds its approach). ACE over ``ace_threshold`` and one active follower's share of the
   entries above ``dominance_share`` -> ``isolate`` it (ISOLATED, ``CommandMode(isolate_mode)``);
   otherwise, when the base graph is sparser than ``dense_topology`` -> ``densify``. Otherwise
   nothing (no decision is repeated tick after tick).

Every graph change recomputes the applied graph as ``rewire(base, removed, rule)``, checks its
spectrum against the certified interval and, if it is not covered (and no pending re-synthesis
covers it), adds ``Resynthesize`` on :func:`covering_interval`.
"""

from __future__ import annotations

import math
from typing import Any

from gcs.control.topology import Topology, TopologyError, preset
from protocol.ardupilot import PlaneMode

from .checks import check_interval, check_time, fmt_spectrum
from .config import SecurityConfig
from .rewiring import covered, covering_interval, rewire, same_graph, sparser
from .types import (
    Action,
    CommandMode,
    Decision,
    DecisionKind,
    Reset,
    ResyncReference,
    Resynthesize,
    SecurityCommandError,
    Status,
    TickObs,
    UseVirtualLeader,
    VehicleObs,
)

__all__ = ["SecuritySchema"]

_K = DecisionKind
_IN_GRAPH = (Status.ACTIVE, Status.REJOINING)


def _mode_name(mode: int | None) -> str:
    if mode is None:
        return "unknown"
    try:
        return PlaneMode(mode).name
    except ValueError:
        return f"mode {mode}"


class SecuritySchema:
    """State: the base graph, the applied graph (base minus the removed followers, rewired), each
    follower's :class:`Status`, the certified interval, a pending re-synthesis, the virtual-leader
    flag and the epoch. A quiet tick is one O(n) pass over the followers (no allocation beyond two
    empty lists); a decision costs a rewiring (O(n + e)), a new Topology and one symmetric
    eigendecomposition. A configured vehicle absent from a tick counts as link down, from the very
    first tick on: feed the schema once the link layer has had its chance to hear the fleet."""

    def __init__(self, config: SecurityConfig) -> None:
        if not isinstance(config, SecurityConfig):
            raise TypeError(f"config: expected a SecurityConfig, got {type(config).__name__}")
        self.config = config
        self._followers = config.follower_sysids
        self._node = {s: k + 1 for k, s in enumerate(self._followers)}
        self._base = config.base
        self._dense = preset(config.dense_topology, config.n)
        self._status = [Status.ACTIVE] * config.n
        self._up_since: list[float | None] = [None] * config.n
        self._leader_up_since: float | None = None
        self._virtual_leader = False
        self._interval = config.interval
        self._pending: tuple[float, float] | None = None
        self._epoch = 0
        self._applied = rewire(self._base, (), config.rewire_rule).topology
        self._eigs = self._spectrum(self._applied)
        self._t0: float | None = None
        self._t_last = -math.inf
        self._t_change = -math.inf
        self._ace: float | None = None
        n = config.n
        self._all = frozenset((config.leader_sysid, *config.follower_sysids))
        self._lost_at: list[float] = [-math.inf] * n  # last valid message before the link was lost
        self._near_since: list[float | None] = [None] * n  # REJOINING: within rejoin_radius_m since
        self._rejoin_at: list[float] = [-math.inf] * n
        self._exclude_until: list[float] = [-math.inf] * n  # out of the ACE rule until (converging)
        self._commanded: dict[int, tuple[int, float]] = {}  # sysid -> (mode we commanded, when)
        self._leader_why: str | None = None  # "lost" | "parked" while the virtual leader is on
        self._lead_lost_at = -math.inf
        self._prev_up: frozenset[int] = frozenset()
        self._restored_at: list[float] = [-math.inf] * n
        self._outage: tuple[str, float, frozenset[int]] | None = None  # (source, start, members)
        self._outage_ok_since: float | None = None  # in an outage: every member up, ticks on time since
        self._quiet_until = -math.inf  # no ACE decision before (a hand-back or an outage settling)
        self._over_since: float | None = None  # ACE over the threshold continuously since

    # ------------------------------------------------------------------------------ state queries
    @property
    def topology(self) -> Topology:
        """The applied graph (node indices)."""
        return self._applied

    @property
    def base(self) -> Topology:
        """The configured (or operator-set, or densified) graph the applied one derives from."""
        return self._base

    @property
    def epoch(self) -> int:
        return self._epoch

    @property
    def virtual_leader(self) -> bool:
        return self._virtual_leader

    @property
    def interval(self) -> tuple[float, float]:
        """Eigenvalue interval the installed gain certifies."""
        return self._interval

    @property
    def pending_interval(self) -> tuple[float, float] | None:
        """Interval of the re-synthesis requested and not yet reported, if any."""
        return self._pending

    @property
    def eigenvalues(self) -> tuple[float, ...]:
        """Ascending eigenvalues of the applied H (active followers)."""
        return self._eigs

    @property
    def covered(self) -> bool:
        """True when the installed gain certifies the applied graph."""
        return covered(self._eigs, self._interval)

    @property
    def ace(self) -> float | None:
        """ACE over the vehicles in the graph at the last tick, m^2 s."""
        return self._ace

    def status(self, sysid: int) -> Status:
        """Status of a follower; the leader is LOST while the virtual leader is on after a link loss,
        PARKED while it is on after a mode change."""
        if sysid == self.config.leader_sysid:
            if not self._virtual_leader:
                return Status.ACTIVE
            return Status.PARKED if self._leader_why == "parked" else Status.LOST
        return self._status[self._node_of(sysid) - 1]

    def node_of(self, sysid: int) -> int:
        """Topology node of a sysid (leader 0)."""
        return 0 if sysid == self.config.leader_sysid else self._node_of(sysid)

    def sysid_of(self, node: int) -> int:
        if node == 0:
            return self.config.leader_sysid
        if not 1 <= node <= len(self._followers):
            raise SecurityCommandError(f"node: {node} out of range 0..{len(self._followers)}")
        return self._followers[node - 1]

    def removed(self) -> tuple[int, ...]:
        """Sysids out of the graph (LOST, ISOLATED or PARKED), in follower order (a REJOINING one is
        pinned to the leader, so it is in the graph)."""
        return tuple(s for s, st in zip(self._followers, self._status, strict=True)
                     if st not in _IN_GRAPH)

    @property
    def t_last_s(self) -> float:
        """Time of the last tick or command (-inf before the first): a report must not be earlier."""
        return self._t_last

    @property
    def outage(self) -> tuple[str, float] | None:
        """(source, start time) of the common-mode outage in progress, if any."""
        return None if self._outage is None else self._outage[:2]

    def state_dict(self) -> dict[str, Any]:
        """JSON-able snapshot (for the bus's ``topology`` key)."""
        return {
            "epoch": self._epoch,
            "base": self._base.to_dict(),
            "applied": self._applied.to_dict(),
            "eigenvalues": list(self._eigs),
            "interval": list(self._interval),
            "covered": self.covered,
            "pending_interval": list(self._pending) if self._pending else None,
            "virtual_leader": self._virtual_leader,
            "leader_sysid": self.config.leader_sysid,
            "follower_sysids": list(self._followers),
            "status": {str(s): st.value for s, st in zip(self._followers, self._status, strict=True)},
        }

    # ------------------------------------------------------------------------------------- tick
    def tick(self, obs: TickObs) -> tuple[Decision, ...]:
        """Run the rules (module doc) on one tick's observations; returns this tick's decisions.

        The ACE the rules use is over the vehicles still in the graph: the leader (unless the virtual
        leader is on: its error is then unknown) and the ACTIVE followers outside their convergence
        exclusion window, ``sum(ace_entry) / (2 * count)``; with nobody removed or converging it is the
        service's ACE. A lost, rejoining, parked or isolated vehicle drifts by design and must not
        trigger a densify or an isolation of somebody else. A non-finite sum skips the ACE rule.
        """
        t = self._check_time(obs.t_s)
        self._commit_time(t)
        cfg = self.config
        veh = obs.vehicles
        out: list[Decision] = []

        ended = self._outage_rule(t, obs)
        if self._outage is not None:  # common-mode outage: the graph and the setpoints are held
            return ()
        if ended is not None:
            out.append(ended)

        lead = veh.get(cfg.leader_sysid)
        d = self._leader(t, lead)
        if d is not None:
            out.append(d)

        total = 0.0 if self._virtual_leader or lead is None else lead.ace_entry
        count = 0 if self._virtual_leader or lead is None else 1
        best, best_e = -1, -math.inf
        decide: list[tuple[int, DecisionKind]] = []
        status, up_since, rejoin_s = self._status, self._up_since, cfg.rejoin_after_s
        excl = self._exclude_until
        for k, sid in enumerate(self._followers):
            o = veh.get(sid)
            st = status[k]
            if o is None or not o.link_up:
                up_since[k] = None
                self._near_since[k] = None
                if st is Status.ACTIVE or st is Status.REJOINING:
                    decide.append((k, _K.LINK_LOST))
                continue
            since = up_since[k]
            if since is None:
                up_since[k] = since = t
            if st is Status.ACTIVE:
                if self._left_guided(t, k, o):
                    decide.append((k, _K.MODE_CHANGE))
                    continue
                if t < excl[k]:
                    continue  # converging after a rejoin or a reset: its entries hold the transient
                e = o.ace_entry
                total += e
                count += 1
                if e > best_e:
                    best, best_e = k, e
            elif st is Status.REJOINING:
                if self._left_guided(t, k, o):
                    decide.append((k, _K.MODE_CHANGE))
                elif t - self._rejoin_at[k] > cfg.rejoin_timeout_s:
                    decide.append((k, _K.ISOLATE))  # not converging: a fault, not a recovery
                elif o.healthy and math.hypot(*o.error_m) <= cfg.rejoin_radius_m:
                    near = self._near_since[k]
                    if near is None:
                        self._near_since[k] = near = t
                    if t - near >= cfg.rejoin_settle_s:
                        decide.append((k, _K.REJOIN_COMPLETE))
                else:
                    self._near_since[k] = None
            elif st is Status.LOST:
                if self._short_loss(t, k, o, t - since):
                    decide.append((k, _K.LINK_RESTORED))
                elif t - since >= rejoin_s:
                    decide.append((k, _K.REJOIN))
        ace = total / (2 * count) if count else 0.0
        self._ace = ace if math.isfinite(ace) else None

        for k, kind in decide:
            o = veh.get(self._followers[k])
            if kind is _K.LINK_LOST:
                out.append(self._link_lost(t, k, o))
            elif kind is _K.MODE_CHANGE:
                assert o is not None
                out.append(self._mode_change(t, k, o))
            elif kind is _K.REJOIN_COMPLETE:
                out.append(self._rejoin_complete(t, k))
            elif kind is _K.LINK_RESTORED:
                assert o is not None
                out.append(self._link_restored(t, k, o))
            elif kind is _K.ISOLATE:
                out.append(self._rejoin_timeout(t, k))
            else:
                out.append(self._rejoin(t, k))
        if out or self._ace is None or ace <= cfg.ace_threshold:
            self._over_since = None
            return tuple(out)
        if self._over_since is None:
            self._over_since = t
        assert self._t0 is not None
        if (t - self._t0 < cfg.arm_after_s or t - self._t_change < cfg.ace_holdoff_s
                or t < self._quiet_until or t - self._over_since < cfg.ace_persist_s):
            return tuple(out)
        d = self._ace_rule(t, ace, total, best, best_e)
        if d is not None:
            self._over_since = None
        return (d,) if d is not None else ()

    # ------------------------------------------------------------------------------------ rules
    def _outage_rule(self, t: float, obs: TickObs) -> Decision | None:
        """Common-mode outage (module doc, rule 0). Starts on a stall of the service (``gap_s`` over
        ``stall_gap_s``) or of the fleet (a link goes down while every link that was up at the last
        tick has been silent for ``fleet_silence_s``); ends when every link that was up at its start
        is up again and the ticks are on time, for ``outage_settle_s`` (one ``common_mode_outage``
        decision, with its source and its length up to the first good tick), or after
        ``common_mode_max_s`` (the decision says ``fallback``; then the per-link rules judge)."""
        cfg = self.config
        veh = obs.vehicles
        up_now = frozenset(s for s, o in veh.items() if o.link_up and s in self._all)
        prev_up, self._prev_up = self._prev_up, up_now
        o_ = self._outage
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
            self._outage = o_ = (source, start, frozenset(members))
            self._outage_ok_since = None
            return None  # the tick that found it: nothing is judged
        source, start, members = o_
        fallback = False
        if members <= up_now and obs.gap_s <= cfg.stall_gap_s:
            # every link back and the tick on time: over once that has held for outage_settle_s (a
            # resumed process catching up on its backlog stalls again at once: the same outage)
            ok = self._outage_ok_since
            if ok is None:
                self._outage_ok_since = ok = t
            if t - ok < cfg.outage_settle_s - 1e-9:  # (tick times are sums of floats)
                return None
            length = ok - start
        else:
            self._outage_ok_since = None
            length = t - start
            if length <= cfg.common_mode_max_s:
                return None  # still out: nothing is judged
            fallback = True
        self._outage = None
        self._outage_ok_since = None
        self._quiet_until = max(self._quiet_until, t + cfg.ace_window_s)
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
            flown = [s for k, s in enumerate(self._followers) if self._status[k] in _IN_GRAPH]
            actions = tuple(Reset(s) for s in ((cfg.leader_sysid, *flown) if not self._virtual_leader
                                               else flown))
            if not self._virtual_leader:
                actions = (*actions, ResyncReference(0.0))
        return self._note(t, _K.COMMON_MODE_OUTAGE, None, reason, actions, change=True,
                          detail={"source": source, "length_s": round(length, 4), "fallback": fallback,
                                  "vehicles": len(members)})

    def _left_guided(self, t: float, k: int, o: VehicleObs) -> bool:
        """Follower ``k`` (link up) is reported out of GUIDED by a HEARTBEAT that is evidence: newer
        than the last loss of its link and not within ``mode_grace_s`` of our own mode command."""
        if o.mode is None or o.mode == self.config.reacquire_mode:
            return False
        t_hb = t - o.mode_age_s
        if t_hb <= self._lost_at[k]:
            return False
        cmd = self._commanded.get(self._followers[k])
        return not (cmd is not None and cmd[0] == self.config.reacquire_mode
                    and t - cmd[1] < self.config.mode_grace_s)

    def _short_loss(self, t: float, k: int, o: VehicleObs, up_s: float) -> bool:
        """A LOST follower whose link is back (for ``restore_after_s``) resumes at once when it is
        still in GUIDED (a HEARTBEAT since the loss says so, or the loss is shorter than its
        GUID_TIMEOUT minus 0.5 s), healthy and within ``resume_radius_m`` of its slot. Not twice
        within ``rejoin_after_s``: a flapping link then waits like a long loss."""
        cfg = self.config
        if up_s < cfg.restore_after_s or t - self._restored_at[k] < cfg.rejoin_after_s:
            return False
        if not o.healthy or math.hypot(*o.error_m) > cfg.resume_radius_m:
            return False
        fresh = t - o.mode_age_s > self._lost_at[k]
        if fresh:
            return o.mode == cfg.reacquire_mode
        down_s = t - self._lost_at[k]
        return o.mode == cfg.reacquire_mode and down_s < cfg.guid_timeout_s - 0.5

    def _leader(self, t: float, o: VehicleObs | None) -> Decision | None:
        """Leader: link down -> ``leader_lost`` + ``UseVirtualLeader(True)`` (once); out of GUIDED with
        its link up -> ``mode_change`` + ``UseVirtualLeader(True)`` (not fought); back (link up for
        ``rejoin_after_s``, or back in GUIDED after a mode change) -> ``leader_restored``: command it
        to GUIDED (it fell to LOITER by GUID_TIMEOUT), re-initialise its observer from its measurement,
        move the reference's phase to where it is and hand the followers back over ``handback_s``.
        The graph does not change (node 0 cannot leave it)."""
        cfg = self.config
        sid = cfg.leader_sysid
        up = o is not None and o.link_up
        if not up:
            self._leader_up_since = None
            if self._virtual_leader and self._leader_why == "lost":
                return None
            was_parked = self._virtual_leader
            if not was_parked:
                self._lead_lost_at = t - (o.link_age_s if o is not None else 0.0)
            self._virtual_leader, self._leader_why = True, "lost"
            age = "no observation" if o is None else f"last valid message {o.link_age_s:.2f} s ago"
            return self._note(
                t, _K.LEADER_LOST, sid,
                f"leader {sid}: link down ({age}); node 0 cannot leave the graph: "
                "followers pinned to the reference trajectory (virtual leader)",
                () if was_parked else (UseVirtualLeader(True),), change=True,
            )
        assert o is not None
        if self._leader_up_since is None:
            self._leader_up_since = t
        fresh = t - o.mode_age_s > self._lead_lost_at
        guided = o.mode == cfg.reacquire_mode
        cmd = self._commanded.get(sid)
        in_grace = cmd is not None and t - cmd[1] < cfg.mode_grace_s
        if not self._virtual_leader:
            if fresh and o.mode is not None and not guided and not in_grace:
                self._virtual_leader, self._leader_why = True, "parked"
                return self._note(
                    t, _K.MODE_CHANGE, sid,
                    f"leader {sid}: {self._mode_words(sid, o)} while its link is up; not fought: "
                    "followers pinned to the reference trajectory (virtual leader)",
                    (UseVirtualLeader(True),), change=True, detail=self._mode_detail(sid, o))
            return None
        if self._leader_why == "parked":
            if not (fresh and guided):
                return None
            return self._restore_leader(t, "back in GUIDED (not by this ground station)", command=False)
        if t - self._leader_up_since < cfg.rejoin_after_s:
            return None
        return self._restore_leader(
            t, f"link up for {t - self._leader_up_since:.2f} s (>= rejoin_after_s {cfg.rejoin_after_s:g}); "
            "commanded to GUIDED", command=True)

    def _restore_leader(self, t: float, why: str, command: bool) -> Decision:
        cfg = self.config
        sid = cfg.leader_sysid
        cmd_mode: tuple[Action, ...] = ()
        if command:
            cmd_mode = (CommandMode(sid, cfg.reacquire_mode),)
            self._commanded[sid] = (cfg.reacquire_mode, t)
        self._virtual_leader, self._leader_why = False, None
        self._quiet_until = max(self._quiet_until, t + cfg.handback_s + cfg.ace_window_s)
        return self._note(
            t, _K.LEADER_RESTORED, sid,
            f"leader {sid}: {why}; its observer restarts from its measurement, the reference phase moves "
            f"to where it is and the followers are handed back to it over {cfg.handback_s:g} s",
            (*cmd_mode, Reset(sid), ResyncReference(cfg.handback_s), UseVirtualLeader(False)),
            change=True,
        )

    def _mode_words(self, sid: int, o: VehicleObs) -> str:
        name = _mode_name(o.mode)
        cmd = self._commanded.get(sid)
        if cmd is not None and cmd[0] == o.mode:
            who = "commanded by this ground station"
        else:
            who = "not commanded by this ground station (an operator or the vehicle itself)"
        fs = "; the vehicle reports a failsafe" if o.failsafe else ""
        return f"left GUIDED for {name} (mode {o.mode}, {who}{fs})"

    def _mode_detail(self, sid: int, o: VehicleObs) -> dict[str, str | int | float | bool | None]:
        cmd = self._commanded.get(sid)
        return {"mode": o.mode, "mode_name": _mode_name(o.mode),
                "commanded": cmd is not None and cmd[0] == o.mode, "failsafe": o.failsafe}

    def _link_lost(self, t: float, k: int, o: VehicleObs | None) -> Decision:
        """An ACTIVE (or REJOINING) follower's link is down: LOST, removed from the graph, the rest
        rewired."""
        sid = self._followers[k]
        age = "no observation" if o is None else f"last valid message {o.link_age_s:.2f} s ago"
        self._lost_at[k] = t - (o.link_age_s if o is not None and math.isfinite(o.link_age_s) else 0.0)
        was = self._status[k]
        self._status[k] = Status.LOST
        return self._regraph(t, _K.LINK_LOST, sid,
                             f"follower {sid} (node {k + 1}, was {was.value}): link down ({age})", ())

    def _mode_change(self, t: float, k: int, o: VehicleObs) -> Decision:
        """A follower in the graph left GUIDED while its link is up: PARKED, out of the graph, not
        fought (no mode command); an operator ``rejoin`` brings it back."""
        sid = self._followers[k]
        self._status[k] = Status.PARKED
        return self._regraph(
            t, _K.MODE_CHANGE, sid,
            f"follower {sid} (node {k + 1}): {self._mode_words(sid, o)} while its link is up (last valid "
            f"message {o.link_age_s:.2f} s ago); parked, not fought (gcs cmd rejoin {sid} brings it back)",
            (), detail=self._mode_detail(sid, o))

    def _link_restored(self, t: float, k: int, o: VehicleObs) -> Decision:
        """A short loss: the follower is back in GUIDED near its slot -> ACTIVE at once, observers
        restarted from its measurement, no mode command (module doc, rule 2)."""
        sid = self._followers[k]
        self._status[k] = Status.ACTIVE
        self._exclude_until[k] = t + self.config.ace_window_s
        self._restored_at[k] = t
        return self._regraph(
            t, _K.LINK_RESTORED, sid,
            f"follower {sid} (node {k + 1}): link back after {t - self._lost_at[k]:.2f} s, still in GUIDED "
            f"and {math.hypot(*o.error_m):.2f} m from its slot (<= resume_radius_m "
            f"{self.config.resume_radius_m:g}): resumes at once, no mode command",
            (Reset(sid),))

    def _rejoin(self, t: float, k: int) -> Decision:
        """A LOST follower's link has been up for ``rejoin_after_s`` (and it is not back in GUIDED near
        its slot): REJOINING, pinned to the leader only; it loitered by its own GUID_TIMEOUT
        failsafe, so the decision commands it back to ``reacquire_mode`` and asks the service to
        re-initialise its observers from its measured state (``Reset``)."""
        sid = self._followers[k]
        since = self._up_since[k]
        assert since is not None
        return self._start_rejoin(
            t, k, _K.REJOIN,
            f"follower {sid} (node {k + 1}): link up for {t - since:.2f} s "
            f"(>= rejoin_after_s {self.config.rejoin_after_s:g}); staged: pinned to the leader only "
            f"until within {self.config.rejoin_radius_m:g} m of its slot")

    def _start_rejoin(self, t: float, k: int, kind: DecisionKind, reason: str) -> Decision:
        sid = self._followers[k]
        self._status[k] = Status.REJOINING
        self._near_since[k] = None
        self._rejoin_at[k] = t
        self._commanded[sid] = (self.config.reacquire_mode, t)
        return self._regraph(t, kind, sid, reason, (CommandMode(sid, self.config.reacquire_mode), Reset(sid)))

    def _rejoin_timeout(self, t: float, k: int) -> Decision:
        """A REJOINING follower still not near its slot after ``rejoin_timeout_s``: it is not
        converging (a fault, not a recovery): ISOLATED, commanded to ``isolate_mode``."""
        cfg = self.config
        sid = self._followers[k]
        self._status[k] = Status.ISOLATED
        self._commanded[sid] = (cfg.isolate_mode, t)
        return self._regraph(
            t, _K.ISOLATE, sid,
            f"follower {sid} (node {k + 1}): rejoining for {t - self._rejoin_at[k]:.1f} s without coming "
            f"within {cfg.rejoin_radius_m:g} m of its slot (> rejoin_timeout_s {cfg.rejoin_timeout_s:g}): "
            f"not converging; isolated, commanded to mode {cfg.isolate_mode}",
            (CommandMode(sid, cfg.isolate_mode),))

    def _rejoin_complete(self, t: float, k: int) -> Decision:
        """A REJOINING follower has been within ``rejoin_radius_m`` for ``rejoin_settle_s``: ACTIVE,
        in the graph; out of the ACE rule for ``ace_window_s`` (its entries hold the approach)."""
        cfg = self.config
        sid = self._followers[k]
        self._status[k] = Status.ACTIVE
        self._exclude_until[k] = t + cfg.ace_window_s
        took = t - self._rejoin_at[k]
        return self._regraph(
            t, _K.REJOIN_COMPLETE, sid,
            f"follower {sid} (node {k + 1}): within {cfg.rejoin_radius_m:g} m of its slot for "
            f"{cfg.rejoin_settle_s:g} s, {took:.1f} s after its rejoin started: back in the graph, out of "
            f"the ACE rule for {cfg.ace_window_s:g} s (its window holds the approach)", (),
            detail={"convergence_s": round(took, 3)})

    def _ace_rule(self, t: float, ace: float, total: float, best: int, best_e: float) -> Decision | None:
        """ACE over threshold: isolate a dominating follower (Fig. 14), else densify a sparse base
        (Table 3: line -> full), else nothing."""
        cfg = self.config
        head = f"ACE {ace:.4g} m^2 s > ace_threshold {cfg.ace_threshold:g}"
        share = best_e / total if best >= 0 and total > 0 else 0.0
        if best >= 0 and share > cfg.dominance_share:
            sid = self._followers[best]
            self._status[best] = Status.ISOLATED
            self._commanded[sid] = (cfg.isolate_mode, t)
            return self._regraph(
                t, _K.ISOLATE, sid,
                f"{head}; follower {sid} (node {best + 1}) holds {share:.0%} of the entries "
                f"({best_e:.4g} of {total:.4g} m^2 s, > dominance_share {cfg.dominance_share:.0%}): "
                f"isolated, commanded to mode {cfg.isolate_mode}",
                (CommandMode(sid, cfg.isolate_mode),), ace=ace,
            )
        if sparser(self._base, self._dense):
            old = self._base
            self._base = self._dense
            lead = f"{share:.0%} (follower {self._followers[best]})" if best >= 0 else "none"
            return self._regraph(
                t, _K.DENSIFY, None,
                f"{head}, largest follower share {lead} <= dominance_share {cfg.dominance_share:.0%}: "
                f"base {old.name!r} ({len(old.edges)} edges, {len(old.pinned)} pinned) -> "
                f"{self._dense.name!r} ({len(self._dense.edges)} edges, {len(self._dense.pinned)} pinned)",
                (), ace=ace,
            )
        return None

    # --------------------------------------------------------------------------- operator commands
    def set_topology(self, t_s: float, topology: Topology | str) -> Decision:
        """Operator: a new base graph (a :class:`Topology` over all followers, valid, nothing isolated,
        or a preset name); the removed followers stay removed (rewired out of it)."""
        t = self._check_time(t_s)
        n = self.config.n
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
        self._commit_time(t)
        old = self._base
        self._base = new
        return self._regraph(t, _K.SET_TOPOLOGY, None, f"operator: base {old.name!r} -> {new.name!r}", ())

    def isolate(self, t_s: float, sysid: int) -> Decision:
        """Operator: isolate follower ``sysid`` (ACTIVE or LOST; it stays out until ``rejoin``)."""
        t = self._check_time(t_s)
        k = self._follower_index(sysid, "isolate")
        st = self._status[k]
        if st is Status.ISOLATED:
            raise SecurityCommandError(f"isolate: follower {sysid} is already isolated")
        self._commit_time(t)
        self._status[k] = Status.ISOLATED
        self._commanded[sysid] = (self.config.isolate_mode, t)
        return self._regraph(
            t, _K.OPERATOR_ISOLATE, sysid,
            f"operator: isolate follower {sysid} (node {k + 1}, was {st.value}); "
            f"commanded to mode {self.config.isolate_mode}",
            (CommandMode(sysid, self.config.isolate_mode),),
        )

    def rejoin(self, t_s: float, sysid: int) -> Decision:
        """Operator: bring an ISOLATED, PARKED (or a LOST, skipping the wait) follower back; its link
        must be up (whatever its mode: this is the operator taking it back). Carries
        ``CommandMode(reacquire_mode)`` and ``Reset`` and starts a staged rejoin (REJOINING)."""
        t = self._check_time(t_s)
        if sysid == self.config.leader_sysid and not isinstance(sysid, bool):
            return self._operator_leader_back(t)
        k = self._follower_index(sysid, "rejoin")
        st = self._status[k]
        if st is Status.ACTIVE or st is Status.REJOINING:
            raise SecurityCommandError(f"rejoin: follower {sysid} is already {st.value}")
        if self._up_since[k] is None:
            raise SecurityCommandError(
                f"rejoin: follower {sysid}'s link is down; it can rejoin once its link is back"
            )
        self._commit_time(t)
        return self._start_rejoin(
            t, k, _K.OPERATOR_REJOIN,
            f"operator: rejoin follower {sysid} (node {k + 1}, was {st.value}), commanded to GUIDED; "
            f"staged: pinned to the leader only until within {self.config.rejoin_radius_m:g} m of its slot")

    def _operator_leader_back(self, t: float) -> Decision:
        """Operator ``rejoin`` of the leader while the followers fly the reference (it was lost, or
        left GUIDED): its link must be up; ``leader_restored`` at once, GUIDED commanded."""
        sid = self.config.leader_sysid
        if not self._virtual_leader:
            raise SecurityCommandError(f"rejoin: the leader {sid} is in the formation already")
        if self._leader_up_since is None:
            raise SecurityCommandError(
                f"rejoin: the leader {sid}'s link is down; it can rejoin once it is back")
        self._commit_time(t)
        return self._restore_leader(t, "operator: rejoin; commanded to GUIDED", command=True)

    # ------------------------------------------------------------------------------- gain reports
    def gain_updated(self, t_s: float, lam_lo: float, lam_hi: float) -> Decision:
        """The service installed an optimal gain certifying ``[lam_lo, lam_hi]``. If that does not
        cover the current graph (the graph changed again meanwhile) and no pending request does, the
        decision asks for a new re-synthesis."""
        t = self._check_time(t_s)
        lo, hi = check_interval(lam_lo, lam_hi)
        self._commit_time(t)
        old = self._interval
        self._interval = (lo, hi)
        p = self._pending
        if p is not None and lo <= p[0] and p[1] <= hi:
            self._pending = None
        return self._regraph(
            t, _K.GAIN_UPDATED, None,
            f"gain installed: certified interval [{old[0]:.4g}, {old[1]:.4g}] -> [{lo:.4g}, {hi:.4g}]", (),
            change=True,
        )

    def gain_failed(self, t_s: float, reason: str) -> Decision:
        """The requested synthesis failed; the old gain (and interval) stays, the request is dropped."""
        t = self._check_time(t_s)
        if not isinstance(reason, str) or not reason.strip():
            raise SecurityCommandError("gain_failed: reason must be a non-empty string")
        self._commit_time(t)
        p = self._pending
        self._pending = None
        req = f"[{p[0]:.4g}, {p[1]:.4g}]" if p else "none pending"
        return self._note(
            t, _K.GAIN_FAILED, None,
            f"re-synthesis {req} failed ({reason.strip()}); keeping the gain certified on "
            f"[{self._interval[0]:.4g}, {self._interval[1]:.4g}]", (), change=False,
        )

    # ---------------------------------------------------------------------------------- helpers
    def _regraph(self, t: float, kind: DecisionKind, sysid: int | None, reason: str,
                 actions: tuple[Action, ...], ace: float | None = None, change: bool = False,
                 detail: dict[str, str | int | float | bool | None] | None = None) -> Decision:
        """Recompute the applied graph from base and statuses, check coverage, build the decision."""
        before = self._applied
        gone = [k + 1 for k, st in enumerate(self._status) if st is not Status.ACTIVE]
        rew = rewire(self._base, gone, self.config.rewire_rule)
        after = rew.topology
        staged = [k + 1 for k, st in enumerate(self._status) if st is Status.REJOINING]
        if staged:  # a rejoining follower hears the leader only: its H row is the pin, no edge
            after = Topology(after.n, after.edges, (*after.pinned, *staged), name=after.name,
                             isolated=after.isolated - frozenset(staged))
        if not same_graph(before, after):
            self._epoch += 1
            self._applied = after
            self._eigs = self._spectrum(after)
            change = True
            reason += f"; applied {after.name}" + (f": {rew.describe()}" if after.isolated else "")
            if staged:
                reason += "; pinned to the leader only: " + ", ".join(
                    str(self._followers[k - 1]) for k in staged)
        cov = covered(self._eigs, self._interval)
        reason += f"; {fmt_spectrum(self._eigs)} " + (
            "inside" if cov else "OUTSIDE"
        ) + f" the certified [{self._interval[0]:.4g}, {self._interval[1]:.4g}]"
        if not cov:
            p = self._pending
            if p is not None and covered(self._eigs, p):
                reason += f"; the pending re-synthesis on [{p[0]:.4g}, {p[1]:.4g}] covers it"
            else:
                lo, hi = covering_interval(self._eigs, self._interval, self.config.resynth_margin)
                self._pending = (lo, hi)
                actions = (*actions, Resynthesize(lo, hi))
                reason += f"; re-synthesis requested on [{lo:.4g}, {hi:.4g}]"
        return self._note(t, kind, sysid, reason, actions, change=change, before=before, ace=ace, cov=cov,
                          detail=detail)

    def _note(self, t: float, kind: DecisionKind, sysid: int | None, reason: str, actions: tuple[Action, ...],
              change: bool, before: Topology | None = None, ace: float | None = None,
              cov: bool | None = None,
              detail: dict[str, str | int | float | bool | None] | None = None) -> Decision:
        if change:
            self._t_change = t
        st = self._status
        return Decision(
            t_s=t, kind=kind, reason=reason, sysid=sysid,
            before=self._applied if before is None else before, after=self._applied,
            eigenvalues=self._eigs, covered=covered(self._eigs, self._interval) if cov is None else cov,
            interval=self._interval, ace=self._ace if ace is None else ace, actions=actions,
            epoch=self._epoch, leader_sysid=self.config.leader_sysid, follower_sysids=self._followers,
            lost=tuple(s for s, x in zip(self._followers, st, strict=True) if x is Status.LOST),
            isolated=tuple(s for s, x in zip(self._followers, st, strict=True) if x is Status.ISOLATED),
            virtual_leader=self._virtual_leader,
            rejoining=tuple(s for s, x in zip(self._followers, st, strict=True) if x is Status.REJOINING),
            parked=tuple(s for s, x in zip(self._followers, st, strict=True) if x is Status.PARKED),
            detail=detail or {},
        )

    @staticmethod
    def _spectrum(topo: Topology) -> tuple[float, ...]:
        return tuple(float(e) for e in topo.eigenvalues())

    def _node_of(self, sysid: Any) -> int:
        if isinstance(sysid, bool) or not isinstance(sysid, int) or sysid not in self._node:
            raise SecurityCommandError(
                f"sysid: {sysid!r} is not a follower of this formation (followers {list(self._followers)}, "
                f"leader {self.config.leader_sysid})"
            )
        return self._node[sysid]

    def _follower_index(self, sysid: Any, what: str) -> int:
        if sysid == self.config.leader_sysid and not isinstance(sysid, bool):
            raise SecurityCommandError(
                f"{what}: {sysid} is the leader (node 0), which cannot leave the graph"
            )
        try:
            return self._node_of(sysid) - 1
        except SecurityCommandError as exc:
            raise SecurityCommandError(f"{what}: {exc}") from None

    def _check_time(self, t_s: Any) -> float:
        return check_time(t_s, self._t_last)

    def _commit_time(self, t: float) -> None:
        if self._t0 is None:
            self._t0 = t
        self._t_last = t
