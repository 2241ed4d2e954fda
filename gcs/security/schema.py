"""The Fig. 15 formation security schema as a pure state machine.

:class:`SecuritySchema` is called once per control tick with a :class:`TickObs` and returns the
decisions of that tick (usually none); operator commands and gain reports are methods that return
their decision. Time is whatever the caller passes as ``t_s`` (non-decreasing); nothing here reads
a clock, sleeps or does I/O. The service carries out each decision's actions in order.

Rules, evaluated in this order within a tick (each one documented on its method):

0. common-mode outage (:func:`.outage.outage_rule`): a stall of the service itself (``TickObs.gap_s`` over
   ``stall_gap_s``) or of the fleet (a link goes down while every link that was up has been silent
   for ``fleet_silence_s``) freezes everything: no rule runs, the graph and statuses are held, until
   every link that was up is up again; then ONE ``common_mode_outage`` decision with its ``source``
   ("gcs" or "fleet") and ``length_s``. Longer than ``common_mode_max_s`` (the vehicles are
   loitering by their GUID_TIMEOUT by then) it ends with ``fallback`` and the rules below judge
   each link on its own.
1. leader (:func:`.recovery.leader_rule`): the leader cannot leave the graph; its link down (or out of GUIDED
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
3. ACE (:func:`_ace_rule`; only when no decision was made this tick, ``arm_after_s`` after the first call,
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

from gcs.control.topology import Topology

from .commands import cmd_isolate, cmd_rejoin, cmd_set_topology, report_gain_failed, report_gain_updated
from .config import SecurityConfig
from .outage import outage_rule
from .recovery import (
    leader_rule,
    left_guided,
    link_lost,
    link_restored,
    mode_change,
    rejoin,
    rejoin_complete,
    rejoin_timeout,
    short_loss,
)
from .rewiring import covered, sparser
from .state import IN_GRAPH, SchemaState
from .types import Decision, DecisionKind, SecurityCommandError, Status, TickObs

__all__ = ["SecuritySchema"]

_K = DecisionKind


class SecuritySchema:
    """State: the base graph, the applied graph (base minus the removed followers, rewired), each
    follower's :class:`Status`, the certified interval, a pending re-synthesis, the virtual-leader
    flag and the epoch. A quiet tick is one O(n) pass over the followers (no allocation beyond two
    empty lists); a decision costs a rewiring (O(n + e)), a new Topology and one symmetric
    eigendecomposition. A configured vehicle absent from a tick counts as link down, from the very
    first tick on: feed the schema once the link layer has had its chance to hear the fleet."""

    def __init__(self, config: SecurityConfig) -> None:
        self._s = SchemaState(config)  # every rule module reads and changes this

    @property
    def config(self) -> SecurityConfig:
        return self._s.config

    # ------------------------------------------------------------------------------ state queries
    @property
    def topology(self) -> Topology:
        """The applied graph (node indices)."""
        return self._s.applied

    @property
    def base(self) -> Topology:
        """The configured (or operator-set, or densified) graph the applied one derives from."""
        return self._s.base

    @property
    def epoch(self) -> int:
        return self._s.epoch

    @property
    def virtual_leader(self) -> bool:
        return self._s.virtual_leader

    @property
    def interval(self) -> tuple[float, float]:
        """Eigenvalue interval the installed gain certifies."""
        return self._s.interval

    @property
    def pending_interval(self) -> tuple[float, float] | None:
        """Interval of the re-synthesis requested and not yet reported, if any."""
        return self._s.pending

    @property
    def eigenvalues(self) -> tuple[float, ...]:
        """Ascending eigenvalues of the applied H (active followers)."""
        return self._s.eigs

    @property
    def covered(self) -> bool:
        """True when the installed gain certifies the applied graph."""
        return covered(self._s.eigs, self._s.interval)

    @property
    def ace(self) -> float | None:
        """ACE over the vehicles in the graph at the last tick, m^2 s."""
        return self._s.ace

    def status(self, sysid: int) -> Status:
        """Status of a follower; the leader is LOST while the virtual leader is on after a link loss,
        PARKED while it is on after a mode change."""
        if sysid == self.config.leader_sysid:
            if not self._s.virtual_leader:
                return Status.ACTIVE
            return Status.PARKED if self._s.leader_why == "parked" else Status.LOST
        return self._s.status[self._s.node_of(sysid) - 1]

    def node_of(self, sysid: int) -> int:
        """Topology node of a sysid (leader 0)."""
        return 0 if sysid == self.config.leader_sysid else self._s.node_of(sysid)

    def sysid_of(self, node: int) -> int:
        if node == 0:
            return self.config.leader_sysid
        if not 1 <= node <= len(self._s.followers):
            raise SecurityCommandError(f"node: {node} out of range 0..{len(self._s.followers)}")
        return self._s.followers[node - 1]

    def removed(self) -> tuple[int, ...]:
        """Sysids out of the graph (LOST, ISOLATED or PARKED), in follower order (a REJOINING one is
        pinned to the leader, so it is in the graph)."""
        return tuple(s for s, st in zip(self._s.followers, self._s.status, strict=True)
                     if st not in IN_GRAPH)

    @property
    def t_last_s(self) -> float:
        """Time of the last tick or command (-inf before the first): a report must not be earlier."""
        return self._s.t_last

    @property
    def outage(self) -> tuple[str, float] | None:
        """(source, start time) of the common-mode outage in progress, if any."""
        return None if self._s.outage is None else self._s.outage[:2]

    def state_dict(self) -> dict[str, Any]:
        """JSON-able snapshot (for the bus's ``topology`` key)."""
        return {
            "epoch": self._s.epoch,
            "base": self._s.base.to_dict(),
            "applied": self._s.applied.to_dict(),
            "eigenvalues": list(self._s.eigs),
            "interval": list(self._s.interval),
            "covered": self.covered,
            "pending_interval": list(self._s.pending) if self._s.pending else None,
            "virtual_leader": self._s.virtual_leader,
            "leader_sysid": self.config.leader_sysid,
            "follower_sysids": list(self._s.followers),
            "status": {str(s): st.value for s, st in zip(self._s.followers, self._s.status, strict=True)},
        }

    def tick(self, obs: TickObs) -> tuple[Decision, ...]:
        """Run the rules (module doc) on one tick's observations; returns this tick's decisions.

        The ACE the rules use is over the vehicles still in the graph: the leader (unless the virtual
        leader is on: its error is then unknown) and the ACTIVE followers outside their convergence
        exclusion window, ``sum(ace_entry) / (2 * count)``; with nobody removed or converging it is the
        service's ACE. A lost, rejoining, parked or isolated vehicle drifts by design and must not
        trigger a densify or an isolation of somebody else. A non-finite sum skips the ACE rule.
        """
        ss = self._s
        t = ss.check_time(obs.t_s)
        ss.commit_time(t)
        cfg = ss.config
        veh = obs.vehicles
        out: list[Decision] = []

        ended = outage_rule(ss, t, obs)
        if ss.outage is not None:  # common-mode outage: the graph and the setpoints are held
            return ()
        if ended is not None:
            out.append(ended)

        lead = veh.get(cfg.leader_sysid)
        d = leader_rule(ss, t, lead)
        if d is not None:
            out.append(d)

        total = 0.0 if ss.virtual_leader or lead is None else lead.ace_entry
        count = 0 if ss.virtual_leader or lead is None else 1
        best, best_e = -1, -math.inf
        decide: list[tuple[int, DecisionKind]] = []
        status, up_since, rejoin_s = ss.status, ss.up_since, cfg.rejoin_after_s
        excl = ss.exclude_until
        for k, sid in enumerate(ss.followers):
            o = veh.get(sid)
            st = status[k]
            if o is None or not o.link_up:
                up_since[k] = None
                ss.near_since[k] = None
                if st is Status.ACTIVE or st is Status.REJOINING:
                    decide.append((k, _K.LINK_LOST))
                continue
            since = up_since[k]
            if since is None:
                up_since[k] = since = t
            if st is Status.ACTIVE:
                if left_guided(ss, t, k, o):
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
                if left_guided(ss, t, k, o):
                    decide.append((k, _K.MODE_CHANGE))
                elif t - ss.rejoin_at[k] > cfg.rejoin_timeout_s:
                    decide.append((k, _K.ISOLATE))  # not converging: a fault, not a recovery
                elif o.healthy and math.hypot(*o.error_m) <= cfg.rejoin_radius_m:
                    near = ss.near_since[k]
                    if near is None:
                        ss.near_since[k] = near = t
                    if t - near >= cfg.rejoin_settle_s:
                        decide.append((k, _K.REJOIN_COMPLETE))
                else:
                    ss.near_since[k] = None
            elif st is Status.LOST:
                if short_loss(ss, t, k, o, t - since):
                    decide.append((k, _K.LINK_RESTORED))
                elif t - since >= rejoin_s:
                    decide.append((k, _K.REJOIN))
        ace = total / (2 * count) if count else 0.0
        ss.ace = ace if math.isfinite(ace) else None

        for k, kind in decide:
            o = veh.get(ss.followers[k])
            if kind is _K.LINK_LOST:
                out.append(link_lost(ss, t, k, o))
            elif kind is _K.MODE_CHANGE:
                assert o is not None
                out.append(mode_change(ss, t, k, o))
            elif kind is _K.REJOIN_COMPLETE:
                out.append(rejoin_complete(ss, t, k))
            elif kind is _K.LINK_RESTORED:
                assert o is not None
                out.append(link_restored(ss, t, k, o))
            elif kind is _K.ISOLATE:
                out.append(rejoin_timeout(ss, t, k))
            else:
                out.append(rejoin(ss, t, k))
        if out or ss.ace is None or ace <= cfg.ace_threshold:
            ss.over_since = None
            return tuple(out)
        if ss.over_since is None:
            ss.over_since = t
        assert ss.t0 is not None
        if (t - ss.t0 < cfg.arm_after_s or t - ss.t_change < cfg.ace_holdoff_s
                or t < ss.quiet_until or t - ss.over_since < cfg.ace_persist_s):
            return tuple(out)
        d = _ace_rule(ss, t, ace, total, best, best_e)
        if d is not None:
            ss.over_since = None
        return (d,) if d is not None else ()

    # ------------------------------------------------------------------ operator commands (.commands)
    def set_topology(self, t_s: float, topology: Topology | str) -> Decision:
        """Operator: a new base graph (a :class:`Topology` over all followers, valid, nothing isolated,
        or a preset name); the removed followers stay removed (rewired out of it)."""
        return cmd_set_topology(self._s, t_s, topology)

    def isolate(self, t_s: float, sysid: int) -> Decision:
        """Operator: isolate follower ``sysid`` (ACTIVE or LOST; it stays out until ``rejoin``)."""
        return cmd_isolate(self._s, t_s, sysid)

    def rejoin(self, t_s: float, sysid: int) -> Decision:
        """Operator: bring an ISOLATED, PARKED (or a LOST, skipping the wait) follower back, or the
        leader while the virtual leader is on; see :func:`.commands.cmd_rejoin`."""
        return cmd_rejoin(self._s, t_s, sysid)

    def gain_updated(self, t_s: float, lam_lo: float, lam_hi: float) -> Decision:
        """The service installed an optimal gain certifying ``[lam_lo, lam_hi]``; see
        :func:`.commands.report_gain_updated`."""
        return report_gain_updated(self._s, t_s, lam_lo, lam_hi)

    def gain_failed(self, t_s: float, reason: str) -> Decision:
        """The requested synthesis failed; the old gain (and interval) stays, the request is dropped."""
        return report_gain_failed(self._s, t_s, reason)


def _ace_rule(ss: SchemaState, t: float, ace: float, total: float, best: int,
              best_e: float) -> Decision | None:
    """ACE over threshold: isolate a dominating follower (Fig. 14), else densify a sparse base
    (Table 3: line -> full), else nothing."""
    cfg = ss.config
    head = f"ACE {ace:.4g} m^2 s > ace_threshold {cfg.ace_threshold:g}"
    share = best_e / total if best >= 0 and total > 0 else 0.0
    if best >= 0 and share > cfg.dominance_share:
        return ss.isolate(
            t, best, _K.ISOLATE,
            f"{head}; follower {ss.followers[best]} (node {best + 1}) holds {share:.0%} of the entries "
            f"({best_e:.4g} of {total:.4g} m^2 s, > dominance_share {cfg.dominance_share:.0%}): "
            "isolated, ", ace=ace)
    if sparser(ss.base, ss.dense):
        old = ss.base
        ss.base = ss.dense
        lead = f"{share:.0%} (follower {ss.followers[best]})" if best >= 0 else "none"
        return ss.regraph(
            t, _K.DENSIFY, None,
            f"{head}, largest follower share {lead} <= dominance_share {cfg.dominance_share:.0%}: "
            f"base {old.name!r} ({len(old.edges)} edges, {len(old.pinned)} pinned) -> "
            f"{ss.dense.name!r} ({len(ss.dense.edges)} edges, {len(ss.dense.pinned)} pinned)",
            (), ace=ace,
        )
    return None
