"""The security schema in the live loop: tick snapshots in, decisions carried out between ticks.

Per tick, :meth:`SecurityDriver.tick` turns the :class:`TickSnapshot` into the schema's
:class:`gcs.security.TickObs` (link state with the link layer's hysteresis, health, formation errors,
each vehicle's share of the sliding-window ACE) and carries out every decision the schema returns, in
order, before the next tick:

* a changed graph -> :meth:`FormationLoop.set_topology` (and the vehicles' statuses);
* ``CommandMode`` -> DO_SET_MODE over the link, off the tick (an isolated vehicle to its failsafe
  mode; a rejoining follower or a returning leader back to GUIDED: the schema only asks for GUIDED
  for a vehicle this ground station was flying, that fell to LOITER by its own GUID_TIMEOUT while
  its link was down, or that an operator rejoins; ``fleet.reacquire`` governs start-up only, and a
  vehicle an operator took out of GUIDED is parked, never fought);
* ``Reset`` -> the vehicle's observers restart from its measured state;
* ``UseVirtualLeader`` -> the followers are pinned to the reference instead of the leader's estimate;
* ``ResyncReference`` -> the reference's phase moves to the leader's measured position, the
  followers are handed back to the leader over the ramp;
* ``Resynthesize`` -> :func:`synthesize_frftc` on the new interval in a worker thread; the tick keeps the
  last gain, and the new one is installed between ticks only when its status is optimal.

Every decision goes to ``on_decision`` (the bus and the event log).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Mapping
from typing import Any

from gcs.control import model
from gcs.control.topology import Topology
from gcs.links.vehicle_view import VehicleView
from gcs.security import (
    CommandMode,
    Decision,
    Reset,
    ResyncReference,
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
            stall_gap_s=cfg.link.link_timeout_s, fleet_silence_s=sec.fleet_silence_s,
            common_mode_max_s=sec.common_mode_max_s, guid_timeout_s=sec.guid_timeout_s,
            resume_radius_m=sec.resume_radius_m, restore_after_s=cfg.link.link_recover_s,
            rejoin_radius_m=sec.rejoin_radius_m, rejoin_settle_s=sec.rejoin_settle_s,
            rejoin_timeout_s=sec.rejoin_timeout_s,
            ace_window_s=sec.ace_window_s, ace_persist_s=sec.ace_persist_s, mode_grace_s=sec.mode_grace_s,
            handback_s=sec.handback_s,
        ))
        self.loop = loop
        self.views = views
        self._set_mode = set_mode
        self._spawn = spawn
        self._on_decision = on_decision
        self._clock = clock
        self._resynth: asyncio.Task[Any] | None = None
        self.decisions: list[Decision] = []
        # HEARTBEAT arrivals per vehicle (count, service time of the tick that saw it change): the
        # mode's age, so a mode from before a link loss is not read as the vehicle's mode now
        self._hb: dict[int, tuple[int, float]] = {}

    # ------------------------------------------------------------------------------ per tick
    def observe(self, snap: TickSnapshot, gap_s: float = 0.0) -> TickObs:
        """The schema's view of one tick: the link layer's verdict as is (a mode is a fact of its
        own: ``mode``/``mode_age_s``), ``healthy`` = link up, GUIDED, no failsafe, finite error;
        ``gap_s``: the service's own gap since its previous tick, s."""
        vehicles = {}
        shares = snap.ace_entries.sum(axis=1).tolist()  # one numpy call, not one per vehicle
        views, hb, t = self.views, self._hb, snap.t_s
        guided = int(PlaneMode.GUIDED)
        for i, v in enumerate(snap.vehicles):
            view = views.get(v.sysid)
            mode = view.mode if view is not None else None
            count = view.heartbeats if view is not None else 0
            seen = hb.get(v.sysid)
            if seen is None or seen[0] != count:
                hb[v.sysid] = seen = (count, t)
            up = v.link_up
            e = v.error_m
            vehicles[v.sysid] = VehicleObs(
                sysid=v.sysid, link_up=up, link_age_s=float(min(v.link_age_s, 1e9)),
                healthy=up and mode == guided and not v.failsafe and math.isfinite(e[0] + e[1]),
                error_m=e, ace_entry=shares[i], mode=mode,
                mode_age_s=t - seen[1] if count else 1e9, failsafe=v.failsafe)
        return TickObs(snap.t_s, vehicles, snap.ace, gap_s=gap_s)

    def tick(self, snap: TickSnapshot, gap_s: float = 0.0) -> tuple[Decision, ...]:
        decisions = self.schema.tick(self.observe(snap, gap_s))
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
            elif isinstance(a, ResyncReference):
                loop.resync_reference(self.views, self._clock(), a.handback_s)
            elif isinstance(a, UseVirtualLeader):
                loop.ctl.virtual_leader = bool(a.on)
            elif isinstance(a, CommandMode):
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
        # an operator command may be dated after the last tick: a report must not go back before it
        snap_t = self.loop.last_t_s
        return max(snap_t if snap_t is not None else 0.0, self.schema.t_last_s)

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
