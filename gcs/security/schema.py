"""The Fig. 15 formation security schema as a pure state machine.

:class:`SecuritySchema` is called once per control tick with a :class:`TickObs` and returns the
decisions of that tick (usually none); operator commands and gain reports are methods that return
their decision. Time is whatever the caller passes as ``t_s`` (non-decreasing); nothing here reads
a clock, sleeps or does I/O. The service carries out each decision's actions in order.

Rules, evaluated in this order within a tick (each one documented on its method):

1. leader link (:meth:`_leader`): the leader cannot leave the graph; its link down -> one
   ``leader_lost`` with ``UseVirtualLeader(True)``; up again for ``rejoin_after_s`` ->
   ``leader_restored`` with ``UseVirtualLeader(False)``.
2. follower links: an ACTIVE follower whose link is down -> ``link_lost`` (LOST, removed, graph
   rewired); a LOST follower whose link has been up continuously for ``rejoin_after_s`` ->
   ``rejoin`` with ``CommandMode(reacquire_mode)`` and ``Reset``. Several in one tick: one decision
   each, applied in ascending follower order (each one's ``after`` is the next one's ``before``).
3. ACE (only when no decision was made this tick, ``arm_after_s`` after the first call and
   ``ace_holdoff_s`` after the last change): ACE over ``ace_threshold`` and one active follower's
   share of the entries above ``dominance_share`` -> ``isolate`` it (ISOLATED, ``CommandMode
   (isolate_mode)``); otherwise, when the base graph is sparser than ``dense_topology`` ->
   ``densify``. Otherwise nothing (no decision is repeated tick after tick).

Every graph change recomputes the applied graph as ``rewire(base, removed, rule)``, checks its
spectrum against the certified interval and, if it is not covered (and no pending re-synthesis
covers it), adds ``Resynthesize`` on :func:`covering_interval`.
"""

from __future__ import annotations

import math
from typing import Any

from gcs.control.topology import Topology, TopologyError, preset

from .checks import check_interval, check_time, fmt_spectrum
from .config import SecurityConfig
from .rewiring import covered, covering_interval, rewire, same_graph, sparser
from .types import (
    Action,
    CommandMode,
    Decision,
    DecisionKind,
    Reset,
    Resynthesize,
    SecurityCommandError,
    Status,
    TickObs,
    UseVirtualLeader,
)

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
        """ACTIVE / LOST / ISOLATED of a follower; the leader is LOST while the virtual leader is on."""
        if sysid == self.config.leader_sysid:
            return Status.LOST if self._virtual_leader else Status.ACTIVE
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
        """Sysids out of the graph (LOST or ISOLATED), in follower order."""
        return tuple(s for s, st in zip(self._followers, self._status, strict=True)
                     if st is not Status.ACTIVE)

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
        leader is on: its error is then unknown) and the ACTIVE followers, ``sum(ace_entry) /
        (2 * count)``; with no follower removed it is the service's ACE. A lost or isolated vehicle
        drifts by design and must not trigger a densify or an isolation of somebody else. A
        non-finite sum skips the ACE rule for the tick.
        """
        t = self._check_time(obs.t_s)
        self._commit_time(t)
        cfg = self.config
        veh = obs.vehicles
        out: list[Decision] = []

        lead = veh.get(cfg.leader_sysid)
        lead_up = lead is not None and lead.link_up
        d = self._leader(t, lead_up, lead.link_age_s if lead is not None else None)
        if d is not None:
            out.append(d)

        total = 0.0 if self._virtual_leader or lead is None else lead.ace_entry
        count = 0 if self._virtual_leader or lead is None else 1
        best, best_e = -1, -math.inf
        lost: list[int] = []
        back: list[int] = []
        status, up_since, rejoin_s = self._status, self._up_since, cfg.rejoin_after_s
        for k, sid in enumerate(self._followers):
            o = veh.get(sid)
            st = status[k]
            if o is not None and o.link_up:
                since = up_since[k]
                if since is None:
                    up_since[k] = since = t
                if st is Status.ACTIVE:
                    e = o.ace_entry
                    total += e
                    count += 1
                    if e > best_e:
                        best, best_e = k, e
                elif st is Status.LOST and t - since >= rejoin_s:
                    back.append(k)
            else:
                up_since[k] = None
                if st is Status.ACTIVE:
                    lost.append(k)
        ace = total / (2 * count) if count else 0.0
        self._ace = ace if math.isfinite(ace) else None

        for k in lost:
            out.append(self._link_lost(t, k, veh.get(self._followers[k])))
        for k in back:
            out.append(self._rejoin(t, k))
        if out or self._ace is None or ace <= cfg.ace_threshold:
            return tuple(out)
        assert self._t0 is not None
        if t - self._t0 < cfg.arm_after_s or t - self._t_change < cfg.ace_holdoff_s:
            return tuple(out)
        d = self._ace_rule(t, ace, total, best, best_e)
        return (d,) if d is not None else ()

    # ------------------------------------------------------------------------------------ rules
    def _leader(self, t: float, up: bool, age_s: float | None) -> Decision | None:
        """Leader link: down -> ``leader_lost`` + ``UseVirtualLeader(True)`` (once); up for
        ``rejoin_after_s`` while the virtual leader is on -> ``leader_restored`` +
        ``UseVirtualLeader(False)``. The graph does not change (node 0 cannot leave it)."""
        if up:
            if self._leader_up_since is None:
                self._leader_up_since = t
            if self._virtual_leader and t - self._leader_up_since >= self.config.rejoin_after_s:
                self._virtual_leader = False
                return self._note(
                    t, _K.LEADER_RESTORED, self.config.leader_sysid,
                    f"leader {self.config.leader_sysid}: link up for {t - self._leader_up_since:.2f} s "
                    f"(>= rejoin_after_s {self.config.rejoin_after_s:g}); followers pinned to the leader "
                    "estimate again",
                    (UseVirtualLeader(False),), change=True,
                )
            return None
        self._leader_up_since = None
        if self._virtual_leader:
            return None
        self._virtual_leader = True
        age = "no observation" if age_s is None else f"last valid message {age_s:.2f} s ago"
        return self._note(
            t, _K.LEADER_LOST, self.config.leader_sysid,
            f"leader {self.config.leader_sysid}: link down ({age}); node 0 cannot leave the graph: "
            "followers pinned to the reference trajectory (virtual leader)",
            (UseVirtualLeader(True),), change=True,
        )

    def _link_lost(self, t: float, k: int, o: Any) -> Decision:
        """An ACTIVE follower's link is down: LOST, removed from the graph, the rest rewired."""
        sid = self._followers[k]
        age = "no observation" if o is None else f"last valid message {o.link_age_s:.2f} s ago"
        self._status[k] = Status.LOST
        return self._regraph(t, _K.LINK_LOST, sid, f"follower {sid} (node {k + 1}): link down ({age})", ())

    def _rejoin(self, t: float, k: int) -> Decision:
        """A LOST follower's link has been up for ``rejoin_after_s``: ACTIVE again; it loitered by its
        own GUID_TIMEOUT failsafe, so the decision commands it back to ``reacquire_mode`` and asks the
        service to re-initialise its observers from its measured state (``Reset``)."""
        sid = self._followers[k]
        since = self._up_since[k]
        assert since is not None
        self._status[k] = Status.ACTIVE
        return self._regraph(
            t, _K.REJOIN, sid,
            f"follower {sid} (node {k + 1}): link up for {t - since:.2f} s "
            f"(>= rejoin_after_s {self.config.rejoin_after_s:g})",
            (CommandMode(sid, self.config.reacquire_mode), Reset(sid)),
        )

    def _ace_rule(self, t: float, ace: float, total: float, best: int, best_e: float) -> Decision | None:
        """ACE over threshold: isolate a dominating follower (Fig. 14), else densify a sparse base
        (Table 3: line -> full), else nothing."""
        cfg = self.config
        head = f"ACE {ace:.4g} m^2 s > ace_threshold {cfg.ace_threshold:g}"
        share = best_e / total if best >= 0 and total > 0 else 0.0
        if best >= 0 and share > cfg.dominance_share:
            sid = self._followers[best]
            self._status[best] = Status.ISOLATED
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
        return self._regraph(
            t, _K.OPERATOR_ISOLATE, sysid,
            f"operator: isolate follower {sysid} (node {k + 1}, was {st.value}); "
            f"commanded to mode {self.config.isolate_mode}",
            (CommandMode(sysid, self.config.isolate_mode),),
        )

    def rejoin(self, t_s: float, sysid: int) -> Decision:
        """Operator: bring an ISOLATED (or a LOST, skipping the wait) follower back; its link must
        be up. Carries ``CommandMode(reacquire_mode)`` and ``Reset`` like an automatic rejoin."""
        t = self._check_time(t_s)
        k = self._follower_index(sysid, "rejoin")
        st = self._status[k]
        if st is Status.ACTIVE:
            raise SecurityCommandError(f"rejoin: follower {sysid} is already active")
        if self._up_since[k] is None:
            raise SecurityCommandError(
                f"rejoin: follower {sysid}'s link is down; it can rejoin once its link is back"
            )
        self._commit_time(t)
        self._status[k] = Status.ACTIVE
        return self._regraph(
            t, _K.OPERATOR_REJOIN, sysid, f"operator: rejoin follower {sysid} (node {k + 1}, was {st.value})",
            (CommandMode(sysid, self.config.reacquire_mode), Reset(sysid)),
        )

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
                 actions: tuple[Action, ...], ace: float | None = None, change: bool = False) -> Decision:
        """Recompute the applied graph from base and statuses, check coverage, build the decision."""
        before = self._applied
        gone = [k + 1 for k, st in enumerate(self._status) if st is not Status.ACTIVE]
        rew = rewire(self._base, gone, self.config.rewire_rule)
        after = rew.topology
        if not same_graph(before, after):
            self._epoch += 1
            self._applied = after
            self._eigs = self._spectrum(after)
            change = True
            reason += f"; applied {after.name}" + (f": {rew.describe()}" if after.isolated else "")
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
        return self._note(t, kind, sysid, reason, actions, change=change, before=before, ace=ace, cov=cov)

    def _note(self, t: float, kind: DecisionKind, sysid: int | None, reason: str, actions: tuple[Action, ...],
              change: bool, before: Topology | None = None, ace: float | None = None,
              cov: bool | None = None) -> Decision:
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
