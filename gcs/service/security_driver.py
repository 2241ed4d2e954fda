"""The security schema in the live loop: tick snapshots in, decisions carried out between ticks.

Per tick, :meth:`SecurityDriver.tick` turns the :class:`TickSnapshot` into the schema's
:class:`gcs.security.TickObs` (link state with the link layer's hysteresis, health, formation errors,
each vehicle's share of the sliding-window ACE) and carries out every decision the schema returns, in
order, before the next tick:

* a changed graph -> :meth:`FormationLoop.set_topology` (and the vehicles' statuses);
* ``CommandMode`` -> DO_SET_MODE over the link, off the tick (an isolated vehicle to its failsafe
  mode; a rejoining one back to GUIDED -- only with ``fleet.reacquire``: without it, a vehicle that
  fell back to LOITER counts as back only once someone has put it in GUIDED);
* ``Reset`` -> the vehicle's observers restart from its measured state;
* ``UseVirtualLeader`` -> the followers are pinned to the reference instead of the leader's estimate;
* ``Resynthesize`` -> :func:`synthesize_frftc` on the new interval in a worker thread; the tick keeps the
  last gain, and the new one is installed between ticks only when its status is optimal.

Every decision goes to ``on_decision`` (the bus and the event log).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Mapping
from typing import Any

from gcs.control import model
from gcs.control.topology import Topology
from gcs.links.vehicle_view import VehicleView
from gcs.security import (
    CommandMode,
    Decision,
    Reset,
    Resynthesize,
    SecurityConfig,
    SecuritySchema,
    TickObs,
    UseVirtualLeader,
    VehicleObs,
)
from gcs.service.config import ServeConfig
from gcs.service.formation_loop import FormationLoop, TickSnapshot
from protocol.ardupilot import PlaneMode, mode_from_name

__all__ = ["SecurityDriver"]

log = logging.getLogger("gcs.security")

DecisionSink = Callable[[Decision], None]
Spawn = Callable[[Any], None]
ModeSetter = Callable[[int, int], Any]  # (sysid, mode) -> coroutine


class SecurityDriver:
    """See the module docstring. ``set_mode(sysid, mode)`` returns a coroutine that commands the mode."""

    def __init__(self, cfg: ServeConfig, loop: FormationLoop, views: Mapping[int, VehicleView], *,
                 set_mode: ModeSetter, spawn: Spawn, on_decision: DecisionSink, clock: Callable[[], float]
                 ) -> None:
        sec = cfg.security
        lo, hi = loop.design.lambda_interval
        self.schema = SecuritySchema(SecurityConfig(
            leader_sysid=cfg.fleet.leader, follower_sysids=tuple(cfg.fleet.followers), base=loop.topology,
            lam_lo=float(lo), lam_hi=float(hi), ace_threshold=sec.ace_threshold,
            dominance_share=sec.dominance_share, ace_holdoff_s=sec.ace_holdoff_s, arm_after_s=sec.arm_after_s,
            rejoin_after_s=sec.rejoin_after_s, rewire_rule=sec.rewire_rule, dense_topology=sec.dense_topology,
            isolate_mode=int(mode_from_name(sec.isolate_mode)), reacquire_mode=int(PlaneMode.GUIDED),
        ))
        self.loop = loop
        self.views = views
        self.reacquire = cfg.fleet.reacquire
        self._set_mode = set_mode
        self._spawn = spawn
        self._on_decision = on_decision
        self._clock = clock
        self._resynth: asyncio.Task[Any] | None = None
        self.decisions: list[Decision] = []

    # ------------------------------------------------------------------------------ per tick
    def observe(self, snap: TickSnapshot) -> TickObs:
        vehicles = {}
        shares = snap.ace_entries.sum(axis=1).tolist()  # one numpy call, not one per vehicle
        for i, v in enumerate(snap.vehicles):
            up = v.link_up
            if not self.reacquire and v.mode != "GUIDED":
                up = False  # not controllable: without reacquire nobody will take it back
            vehicles[v.sysid] = VehicleObs(
                sysid=v.sysid, link_up=up, link_age_s=float(min(v.link_age_s, 1e9)),
                healthy=up and v.mode == "GUIDED" and not v.failsafe, error_m=v.error_m,
                ace_entry=shares[i])
        return TickObs(snap.t_s, vehicles, snap.ace)

    def tick(self, snap: TickSnapshot) -> tuple[Decision, ...]:
        decisions = self.schema.tick(self.observe(snap))
        for d in decisions:
            self.apply(d, snap.t_s)
        return decisions

    # ----------------------------------------------------------------------------- decisions
    def apply(self, d: Decision, t_s: float) -> None:
        """Carry out one decision (from a tick or an operator command)."""
        self.decisions.append(d)
        loop = self.loop
        if d.changed or loop.topology != d.after:
            loop.set_topology(d.after)
        for s in self.schema.config.follower_sysids:
            loop.set_status(s, self.schema.status(s))
        for a in d.actions:
            if isinstance(a, Reset):
                loop.reset_vehicle(a.sysid, self.views, self._clock())
            elif isinstance(a, UseVirtualLeader):
                loop.ctl.virtual_leader = bool(a.on)
            elif isinstance(a, CommandMode):
                if a.mode == PlaneMode.GUIDED and not self.reacquire:
                    log.warning("vehicle %d: not commanding GUIDED (reacquire is off)", a.sysid)
                else:
                    self._spawn(self._set_mode(a.sysid, a.mode))
            elif isinstance(a, Resynthesize):
                self._start_resynthesis(a, t_s)
        self._on_decision(d)

    def _start_resynthesis(self, a: Resynthesize, t_s: float) -> None:
        if self._resynth is not None and not self._resynth.done():
            self._resynth.cancel()  # a newer request supersedes (the thread finishes, its result is dropped)
        self._resynth = asyncio.create_task(self._resynthesize(a.lam_lo, a.lam_hi))

    async def _resynthesize(self, lo: float, hi: float) -> None:
        from gcs.control.design.design_cache import cached_frftc_design

        plant = model.paper_plant()
        L = self.loop.ctl.observer_gain
        try:
            design = await asyncio.to_thread(cached_frftc_design, plant, L, (lo, hi))
        except Exception as exc:  # a solver failure is reported, the old gain stays
            self._finish(self.schema.gain_failed(self._t(), f"synthesis raised {exc!r}"))
            return
        if design.ok:
            self.loop.set_gain(design)
            self._finish(self.schema.gain_updated(self._t(), lo, hi))
        else:
            self._finish(self.schema.gain_failed(self._t(), f"status {design.status}"))

    def _t(self) -> float:
        snap_t = self.loop.last_t_s
        return snap_t if snap_t is not None else 0.0

    def _finish(self, d: Decision) -> None:
        self.apply(d, d.t_s)

    # ----------------------------------------------------------------------------- operator
    def set_topology(self, t_s: float, topology: Topology | str) -> Decision:
        d = self.schema.set_topology(t_s, topology)
        self.apply(d, t_s)
        return d

    def isolate(self, t_s: float, sysid: int) -> Decision:
        d = self.schema.isolate(t_s, sysid)
        self.apply(d, t_s)
        return d

    def rejoin(self, t_s: float, sysid: int) -> Decision:
        d = self.schema.rejoin(t_s, sysid)
        self.apply(d, t_s)
        return d
