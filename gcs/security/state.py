"""The mutable state of the security schema and the two steps every decision shares.

:class:`SchemaState` is what :class:`~.schema.SecuritySchema` owns and the rule modules
(:mod:`.outage`, :mod:`.recovery`, :mod:`.commands`) read and change: the base and applied graphs,
each follower's :class:`Status`, the certified and pending intervals, the virtual-leader flag, the
epoch and the per-follower timers. :meth:`SchemaState.regraph` recomputes the applied graph after a
status change and checks its coverage; :meth:`SchemaState.note` builds the :class:`Decision`.
Internal to the package: its public face is the schema's queries.
"""

from __future__ import annotations

import math
from typing import Any

from gcs.control.topology import Topology, preset

from .checks import check_time, fmt_spectrum
from .config import SecurityConfig
from .rewiring import covered, covering_interval, rewire, same_graph
from .types import Action, CommandMode, Decision, DecisionKind, Resynthesize, SecurityCommandError, Status

__all__ = ["IN_GRAPH", "SchemaState"]

#: statuses of a follower the applied graph holds (a REJOINING one pinned to the leader only)
IN_GRAPH = (Status.ACTIVE, Status.REJOINING)


class SchemaState:
    """Plain attributes (times in s, indices ``k`` = node - 1); see :class:`~.schema.SecuritySchema`."""

    def __init__(self, config: SecurityConfig) -> None:
        if not isinstance(config, SecurityConfig):
            raise TypeError(f"config: expected a SecurityConfig, got {type(config).__name__}")
        self.config = config
        self.followers = config.follower_sysids
        self.node = {s: k + 1 for k, s in enumerate(self.followers)}
        self.base = config.base
        self.dense = preset(config.dense_topology, config.n)
        self.status = [Status.ACTIVE] * config.n
        self.up_since: list[float | None] = [None] * config.n
        self.leader_up_since: float | None = None
        self.virtual_leader = False
        self.interval = config.interval
        self.pending: tuple[float, float] | None = None
        self.epoch = 0
        self.applied = rewire(self.base, (), config.rewire_rule).topology
        self.eigs = self.spectrum(self.applied)
        self.t0: float | None = None
        self.t_last = -math.inf
        self.t_change = -math.inf
        self.ace: float | None = None
        n = config.n
        self.all_sysids = frozenset((config.leader_sysid, *config.follower_sysids))
        self.lost_at: list[float] = [-math.inf] * n  # last valid message before the link was lost
        self.near_since: list[float | None] = [None] * n  # REJOINING: within rejoin_radius_m since
        self.rejoin_at: list[float] = [-math.inf] * n
        self.exclude_until: list[float] = [-math.inf] * n  # out of the ACE rule until (converging)
        self.commanded: dict[int, tuple[int, float]] = {}  # sysid -> (mode we commanded, when)
        self.leader_why: str | None = None  # "lost" | "parked" while the virtual leader is on
        self.lead_lost_at = -math.inf
        self.prev_up: frozenset[int] = frozenset()
        self.restored_at: list[float] = [-math.inf] * n
        self.outage: tuple[str, float, frozenset[int]] | None = None  # (source, start, members)
        self.outage_ok_since: float | None = None  # in an outage: every member up, ticks on time since
        self.quiet_until = -math.inf  # no ACE decision before (a hand-back or an outage settling)
        self.over_since: float | None = None  # ACE over the threshold continuously since

    def isolate(self, t: float, k: int, kind: DecisionKind, reason: str,
                ace: float | None = None) -> Decision:
        """Follower ``k`` (index) ISOLATED and commanded to ``isolate_mode``; ``reason`` gets the mode
        appended. One place for the fault rule, the rejoin timeout and the operator's isolate."""
        sid = self.followers[k]
        mode = self.config.isolate_mode
        self.status[k] = Status.ISOLATED
        self.commanded[sid] = (mode, t)
        return self.regraph(t, kind, sid, f"{reason}commanded to mode {mode}", (CommandMode(sid, mode),),
                            ace=ace)

    def regraph(self, t: float, kind: DecisionKind, sysid: int | None, reason: str,
                 actions: tuple[Action, ...], ace: float | None = None, change: bool = False,
                 detail: dict[str, str | int | float | bool | None] | None = None) -> Decision:
        """Recompute the applied graph from base and statuses, check coverage, build the decision."""
        before = self.applied
        gone = [k + 1 for k, st in enumerate(self.status) if st is not Status.ACTIVE]
        rew = rewire(self.base, gone, self.config.rewire_rule)
        after = rew.topology
        staged = [k + 1 for k, st in enumerate(self.status) if st is Status.REJOINING]
        if staged:  # a rejoining follower hears the leader only: its H row is the pin, no edge
            after = Topology(after.n, after.edges, (*after.pinned, *staged), name=after.name,
                             isolated=after.isolated - frozenset(staged))
        if not same_graph(before, after):
            self.epoch += 1
            self.applied = after
            self.eigs = self.spectrum(after)
            change = True
            reason += f"; applied {after.name}" + (f": {rew.describe()}" if after.isolated else "")
            if staged:
                reason += "; pinned to the leader only: " + ", ".join(
                    str(self.followers[k - 1]) for k in staged)
        cov = covered(self.eigs, self.interval)
        reason += f"; {fmt_spectrum(self.eigs)} " + (
            "inside" if cov else "OUTSIDE"
        ) + f" the certified [{self.interval[0]:.4g}, {self.interval[1]:.4g}]"
        if not cov:
            p = self.pending
            if p is not None and covered(self.eigs, p):
                reason += f"; the pending re-synthesis on [{p[0]:.4g}, {p[1]:.4g}] covers it"
            else:
                lo, hi = covering_interval(self.eigs, self.interval, self.config.resynth_margin)
                self.pending = (lo, hi)
                actions = (*actions, Resynthesize(lo, hi))
                reason += f"; re-synthesis requested on [{lo:.4g}, {hi:.4g}]"
        return self.note(t, kind, sysid, reason, actions, change=change, before=before, ace=ace, cov=cov,
                          detail=detail)

    def note(self, t: float, kind: DecisionKind, sysid: int | None, reason: str, actions: tuple[Action, ...],
              change: bool, before: Topology | None = None, ace: float | None = None,
              cov: bool | None = None,
              detail: dict[str, str | int | float | bool | None] | None = None) -> Decision:
        if change:
            self.t_change = t
        st = self.status
        return Decision(
            t_s=t, kind=kind, reason=reason, sysid=sysid,
            before=self.applied if before is None else before, after=self.applied,
            eigenvalues=self.eigs, covered=covered(self.eigs, self.interval) if cov is None else cov,
            interval=self.interval, ace=self.ace if ace is None else ace, actions=actions,
            epoch=self.epoch, leader_sysid=self.config.leader_sysid, follower_sysids=self.followers,
            lost=tuple(s for s, x in zip(self.followers, st, strict=True) if x is Status.LOST),
            isolated=tuple(s for s, x in zip(self.followers, st, strict=True) if x is Status.ISOLATED),
            virtual_leader=self.virtual_leader,
            rejoining=tuple(s for s, x in zip(self.followers, st, strict=True) if x is Status.REJOINING),
            parked=tuple(s for s, x in zip(self.followers, st, strict=True) if x is Status.PARKED),
            detail=detail or {},
        )

    @staticmethod
    def spectrum(topo: Topology) -> tuple[float, ...]:
        return tuple(float(e) for e in topo.eigenvalues())

    def node_of(self, sysid: Any) -> int:
        if isinstance(sysid, bool) or not isinstance(sysid, int) or sysid not in self.node:
            raise SecurityCommandError(
                f"sysid: {sysid!r} is not a follower of this formation (followers {list(self.followers)}, "
                f"leader {self.config.leader_sysid})"
            )
        return self.node[sysid]

    def follower_index(self, sysid: Any, what: str) -> int:
        if sysid == self.config.leader_sysid and not isinstance(sysid, bool):
            raise SecurityCommandError(
                f"{what}: {sysid} is the leader (node 0), which cannot leave the graph"
            )
        try:
            return self.node_of(sysid) - 1
        except SecurityCommandError as exc:
            raise SecurityCommandError(f"{what}: {exc}") from None

    def check_time(self, t_s: Any) -> float:
        return check_time(t_s, self.t_last)

    def commit_time(self, t: float) -> None:
        if self.t0 is None:
            self.t0 = t
        self.t_last = t
