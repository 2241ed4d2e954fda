"""``gcs serve``: the live loop that wires the fleet link, the control tick and (later) security and bus.

One asyncio process, structured concurrency (a TaskGroup): the link's receive tasks, the GCS
HEARTBEAT at 1 Hz, the status line, and the main task -- start-up, then the deadline-scheduled control
tick (``next_deadline += dt``: lateness is measured and counted, never ``sleep(dt)`` drift).

Start-up: wait until every configured vehicle has been heard (HEARTBEAT and LOCAL_POSITION_NED) and
ask for the position stream at ``link.telemetry_hz``. A vehicle in another mode than GUIDED is
re-acquired (DO_SET_MODE GUIDED, arm if needed) only with ``fleet.reacquire``; without it the service
says which vehicle is in which mode and waits (a failsafe is never silently overridden) until the
start-up timeout (:mod:`gcs.service.acquisition`). Then the formation starts from the measured states
(the leader circle through the leader's position and velocity).

Each tick: liveness -> :class:`FormationLoop` (observers, law, setpoints) -> a
SET_POSITION_TARGET_LOCAL_NED per flown vehicle (position, velocity, acceleration feedforward, moved
along its own motion to the send time when the tick is late) -> scenario actions due -> tick hooks
(the :class:`TickSnapshot` seam). SIGINT/SIGTERM (``stop``) end the tick: nothing more is sent, the
tlog is closed complete.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.control import topology as topo
from gcs.links.envelope import SetpointEnvelope
from gcs.links.fleet_link import FleetLink, FleetLinkError
from gcs.links.gate import GateLimits
from gcs.links.pinning import PinLimits
from gcs.scenario.plan import InjectFault, InjectSaturation, ScenarioPlan, SetParam, SetTopology
from gcs.service.acquisition import FleetAcquisition, ServiceError
from gcs.service.config import ServeConfig
from gcs.service.formation_loop import FormationLoop, TickSnapshot
from gcs.service.recorder import RunRecorder
from gcs.service.requests import MessageWaiter, RequestError, set_mode, set_param
from gcs.service.security_driver import SecurityDriver
from gcs.service.tick_stats import TickStats

if TYPE_CHECKING:
    from gcs.service.bus_bridge import BusBridge
from protocol import ardupilot, sim_params
from protocol.link import DeadlineScheduler
from protocol.net import parse_host_port

__all__ = ["LiveService", "ServiceError", "TickStats"]

log = logging.getLogger("gcs.service")

_TYPE_MASK = int(ardupilot.TYPE_MASK_POS_VEL_ACC)


class _Done(Exception):
    """The run's duration is over (or stop was requested)."""


TickHook = Callable[[TickSnapshot], None]


class LiveService:
    """See the module docstring. ``run()`` returns the process exit code (0 on a clean stop)."""

    def __init__(
        self,
        cfg: ServeConfig,
        *,
        signing_key: bytes | None = None,
        scenario: ScenarioPlan | None = None,
        duration_s: float | None = None,
        tlog_path: Path | None = None,
        say: Callable[[str], None] = print,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = cfg
        self.say = say
        self.clock = clock
        self.wall_clock = wall_clock
        self.scenario = scenario
        self.duration_s = scenario.duration_s if duration_s is None and scenario is not None else duration_s
        sysids = cfg.fleet.sysids
        lk = cfg.link
        gt = cfg.gate
        self.link = FleetLink(
            sysids, listen=parse_host_port(lk.listen, allow_port_zero=True), gcs_sysid=lk.gcs_sysid,
            gcs_compid=lk.gcs_compid, signing_key=signing_key,
            forward=[parse_host_port(f) for f in lk.forward_list] or None, tlog_path=tlog_path,
            link_timeout_s=lk.link_timeout_s, link_recover_s=lk.link_recover_s,
            link_adaptive=lk.gap_model(), clock=clock,
            wall_clock=wall_clock,
            gate=GateLimits(airspeed_max_mps=gt.airspeed_max_mps, wind_max_mps=gt.wind_max_mps,
                            accel_max_mps2=gt.accel_max_mps2, jump_margin_m=gt.jump_margin_m,
                            persist_s=gt.persist_s, suspect_rejects=gt.suspect_rejects,
                            suspect_window_s=gt.suspect_window_s),
            pin=PinLimits(switch_silent_s=lk.pin_switch_silent_s, switch_min_frames=lk.pin_switch_frames,
                          switch_min_span_s=lk.pin_switch_span_s),
            read_only=lk.forward_read_only, tool_event_period_s=lk.tool_event_period_s,
            duplicate_event_period_s=lk.duplicate_event_period_s,
        )
        #: per-vehicle failures of the tick's send work (contained: counted, logged once per vehicle)
        self.vehicle_errors: dict[int, int] = {}
        self.storage_errors: dict[str, int] = {}
        self.waiter = MessageWaiter()
        self.link.on_message = self.waiter.feed
        ctl = cfg.control
        n = len(sysids) - 1
        start_top = scenario.initial_topology if scenario is not None else topo.preset(ctl.topology, n)
        self.loop = FormationLoop(
            sysids, offsets_ne_m=ctl.offsets_ne_m(len(sysids) - 1), topology=start_top,
            omega_rad_s=ctl.omega_rad_s, radius_m=ctl.radius_m, rate_hz=ctl.rate_hz,
            lambda_interval=ctl.lambda_interval, setpoint_mode=ctl.setpoint_mode, do_gain=ctl.do_gain,
            link_timeout_s=lk.link_timeout_s, ace_window_s=cfg.security.ace_window_s,
            accel_limits=ctl.limits(), max_reference_gap=ctl.max_reference_gap,
            max_extrapolation_s=ctl.max_extrapolation_s,
        )
        self.stats = TickStats()
        self.recorder = RunRecorder(len(sysids))
        self.hooks: list[TickHook] = []
        self.t0_mono: float | None = None  # formation start (tick 0's deadline)
        self._pending_actions = deque(scenario.actions) if scenario is not None else deque()
        self._background: set[asyncio.Task[Any]] = set()
        self._stopping = False
        self.last_snapshot: TickSnapshot | None = None
        # a scenario drives the graph itself (gcs compare); otherwise the schema does
        self.security: SecurityDriver | None = None
        if cfg.security.enabled and scenario is None:
            self.security = SecurityDriver(cfg, self.loop, self.link.views, set_mode=self._command_mode,
                                           spawn=self.spawn, on_decision=self._on_decision, clock=clock)
        self.decision_sinks: list[Callable[[Any], None]] = []
        self.link_sinks: list[Callable[[int, str, float], None]] = []
        self.bridge: BusBridge | None = None
        self._t_open: float | None = None
        # start-up and the position streams; spawn looked up at call time (tests replace it)
        self.acquisition = FleetAcquisition(cfg, self.link, self.waiter, say=say,
                                            spawn=lambda coro: self.spawn(coro), clock=clock)

    # ------------------------------------------------------------------------------- run
    async def run(self, stop: asyncio.Event | None = None,
                  on_ready: Callable[[LiveService], None] | None = None) -> int:
        stop = stop if stop is not None else asyncio.Event()
        await self.link.open()
        self._t_open = self.clock()
        try:
            self._open_bridge()
            host, port = self.link.local_addr
            fwd = self.cfg.link.forward
            self.say(f"gcs: listening udp {host}:{port} for vehicles {self.cfg.fleet.sysids}"
                     + (f", forwarding to udp {fwd}" if fwd else ", no forwarding"))
            if on_ready is not None:
                on_ready(self)
            try:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self.link.serve(), name="link")
                    tg.create_task(self._heartbeats(), name="heartbeat")
                    tg.create_task(self._status_lines(), name="status")
                    tg.create_task(self._main(), name="main")
                    tg.create_task(self._stop_waiter(stop), name="stop")
            except* _Done:
                pass
            except* (ServiceError, FleetLinkError) as eg:
                raise eg.exceptions[0] from None  # one clear error for the caller, not a group
        finally:
            self._stopping = True
            for task in list(self._background):
                task.cancel()
            try:
                if self.bridge is not None:
                    await asyncio.to_thread(self.bridge.close)  # the bus flushes events, then closes
            except (OSError, ValueError) as exc:  # a full disk at the last event: counted, still exit 0
                self._storage_error("shutdown", exc)
            finally:
                self.link.close()
        return 0

    def _storage_error(self, what: str, exc: BaseException) -> None:
        n = self.storage_errors[what] = self.storage_errors.get(what, 0) + 1
        if n == 1:
            self.say(f"gcs: storage error ({what}): {getattr(exc, 'strerror', None) or exc}; flying on")

    def _open_bridge(self) -> None:
        """The Zenoh bus (unless ``bus.enabled`` is off) and the event log, wired as tick hook and
        decision and link sinks."""
        from gcs.eventlog import EventLog
        from gcs.service.bus_bridge import BusBridge

        cfg = self.cfg
        log_path = cfg.security.event_log
        event_log = None
        if log_path:
            try:
                event_log = EventLog(log_path)
            except OSError as exc:  # an unwritable log must not keep the formation on the ground
                self._storage_error("event_log", exc)
        bus = None
        if cfg.bus.enabled:
            from gcs.service.bus_bridge import open_bus

            bus = open_bus(cfg, event_log)  # credentials, rate limits; AuthError
        self.bridge = bridge = BusBridge(self, bus, event_log, wall_clock=self.wall_clock)
        bridge.start(asyncio.get_running_loop())
        self.hooks.append(bridge.on_tick)
        self.link.on_event = lambda kind, reason, sysid, detail: bridge.service_event(
            kind, reason, sysid=sysid, **detail)
        if event_log is not None:
            event_log.on_error = lambda exc: bridge.service_event(
                "storage_error", f"event log {event_log.path}: {getattr(exc, 'strerror', None) or exc}; "
                "events go on on the bus only", what="event_log", path=str(event_log.path))
        self.decision_sinks.append(bridge.on_decision)
        self.link_sinks.append(bridge.on_link)
        if bus is not None:
            self.say(f"gcs: zenoh {cfg.bus.mode}: " + bus.settings.describe()
                     + f", keys formation/{cfg.formation_id}/**")

    def service_time_s(self, t_mono_s: float | None = None) -> float:
        """Formation time of clock time ``t_mono_s`` (default now): s since the formation's first
        tick; 0 before the formation has started."""
        if self.t0_mono is None:
            return 0.0
        return (self.clock() if t_mono_s is None else t_mono_s) - self.t0_mono

    def vehicle_time_s(self, sysid: int) -> float:
        """Vehicle ``sysid``'s own clock now (its time_boot, s); 0 when it has sent no position yet."""
        off = self.link.views[sysid].time_offset_s
        return 0.0 if off is None else max(0.0, self.clock() + off)

    async def write_params(self, sysid: int, writes: list[tuple[str, float]]) -> tuple[bool, str | None]:
        """PARAM_SET each write in order, each acknowledged by its PARAM_VALUE; (ok, error)."""
        try:
            for name, value in writes:
                await set_param(self.link, self.waiter, sysid, name, value)
        except RequestError as exc:
            return False, str(exc)
        self.say(f"gcs t={self.service_time_s():.2f}s: vehicle {sysid}: "
                 + ", ".join(f"{n}={v:g}" for n, v in writes))
        return True, None

    async def _stop_waiter(self, stop: asyncio.Event) -> None:
        await stop.wait()
        raise _Done

    async def _heartbeats(self) -> None:
        period = 1.0 / self.cfg.link.heartbeat_hz
        while True:
            self.link.heartbeat()
            await asyncio.sleep(period)

    async def _status_lines(self) -> None:
        while True:
            await asyncio.sleep(self.cfg.status.interval_s)
            self.say(self.status_line())

    def status_line(self) -> str:
        snap = self.last_snapshot
        if snap is None:
            heard = sum(1 for v in self.link.views.values() if v.heartbeats)
            return f"gcs: waiting for vehicles: {heard}/{len(self.link.views)} heard"
        up = sum(1 for v in snap.vehicles if v.link_up)
        worst = max(snap.vehicles, key=lambda v: math.hypot(*v.error_m))
        p = self.stats.percentiles_ms()
        return (f"gcs t={snap.t_s:.1f}s: {up}/{len(snap.vehicles)} vehicles up, worst error "
                f"{math.hypot(*worst.error_m):.2f} m (sysid {worst.sysid}), ACE {snap.ace:.2f}, tick "
                f"lateness p99 {p.get('lateness_p99_ms', 0.0):.1f} ms, "
                f"late {self.stats.late}/{self.stats.ticks}")

    # ---------------------------------------------------------------------------- start-up
    async def _main(self) -> None:
        await self._acquire()
        await self._ticks()
        raise _Done

    async def _acquire(self) -> None:
        where = await self.acquisition.acquire()
        views = self.link.views
        self.say(f"gcs: {len(views)} vehicles acquired in GUIDED: {where}")
        if self.bridge is not None:
            self.bridge.service_event("vehicle_acquired", f"{len(views)} vehicles in GUIDED: {where}")

    def spawn(self, coro: Any) -> None:
        """Run ``coro`` in the background (cancelled at shutdown)."""
        task = asyncio.create_task(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    # -------------------------------------------------------------------------------- ticks
    async def _ticks(self) -> None:
        period = 1.0 / self.cfg.control.rate_hz
        sched = DeadlineScheduler(period, self.clock, max_lag_s=2.0 * period)
        sched.restart()
        st = self.stats
        end = self.duration_s
        views = self.link.views
        prev_start: float | None = None
        while True:
            delay = sched.delay()
            await asyncio.sleep(delay if delay > 0 else 0)
            deadline = sched.next_deadline
            now = self.clock()
            gap_s = 0.0 if prev_start is None else now - prev_start
            prev_start = now
            if gap_s > 2.0 * period:  # late: read what waits before judging anyone's link
                await self._drain_rx()
            if self.t0_mono is None:  # the formation's t = 0 is the first tick's deadline
                self.t0_mono = deadline
                self.loop.start(views, deadline)
                gt = self.cfg.gate
                self.link.envelope = SetpointEnvelope.for_formation(
                    self.loop._centre, self.loop.radius_m, self.cfg.control.offsets_ne_m(self.loop.N),
                    margin_m=gt.reach_margin_m, speed_max_mps=gt.airspeed_max_mps,
                    accel_max_mps2=gt.accel_max_mps2)
                gc.collect()  # start-up garbage out, the long-lived objects out of the collector's way
                gc.freeze()
                self.say(f"gcs: formation started: leader {self.cfg.fleet.leader}, followers "
                         f"{self.cfg.fleet.followers}, topology {self.loop.topology.name}, circle centre "
                         f"(N, E) = ({self.loop.centre_ne[0]:.1f}, {self.loop.centre_ne[1]:.1f}) m")
            t_s = deadline - self.t0_mono
            if end is not None and t_s > end + 1e-9:
                return
            self.link.update_liveness(now)
            self._report_links(t_s)
            setpoints, snap = self.loop.tick(t_s, deadline, views)
            send_t = self.clock()
            boot_ms = int(t_s * 1000)
            for sp in setpoints:  # packed without a message object (the tick's hot path)
                try:
                    e = sp.extrapolated(send_t)
                    self.link.send_setpoint(e.sysid, boot_ms, _TYPE_MASK, e.pos_ned_m, e.vel_ned_mps,
                                            e.acc_ned_mps2, e.yaw_rad)
                except Exception as exc:  # one vehicle's bad numbers never take the process down
                    self._vehicle_error(sp.sysid, exc)
            self.recorder.record(snap)
            self.last_snapshot = snap
            self._run_actions(t_s)
            if self.security is not None:
                self.security.tick(snap, gap_s)
            if st.ticks % 25 == 0:
                self.acquisition.keep_streams(now)
            for hook in self.hooks:
                hook(snap)
            st.ticks += 1
            st.lateness_s.append(max(0.0, now - deadline))
            st.compute_s.append(self.clock() - now)
            sched.step_done()
            st.late, st.skipped = sched.late, sched.skipped

    async def _drain_rx(self, budget_s: float = 0.05) -> None:
        """Let the event loop read the datagrams a stall left in the socket (one per loop iteration),
        bounded by ``budget_s``: after a SIGSTOP the tick's timer is due before the readers ran, and
        judging liveness then reads a full fleet as lost."""
        until = self.clock() + budget_s
        while self.link.rx_pending() and self.clock() < until:
            await asyncio.sleep(0)

    def _event_log_errors(self) -> int:
        el = self.bridge.event_log if self.bridge is not None else None
        return el.errors if el is not None else 0

    def _vehicle_error(self, sysid: int, exc: Exception) -> None:
        n = self.vehicle_errors[sysid] = self.vehicle_errors.get(sysid, 0) + 1
        if n == 1:
            log.error("vehicle %d: setpoint not sent (%s: %s); counted, the others fly on", sysid,
                      type(exc).__name__, exc)
            if self.bridge is not None:
                self.bridge.service_event("vehicle_error", f"vehicle {sysid}: setpoint not sent "
                                          f"({type(exc).__name__}: {exc})", sysid=sysid)

    def _report_links(self, t_s: float) -> None:
        for sysid, state, t in self.link.drain_link_events():
            lv = self.link.views[sysid].liveness
            if state == "lost":
                silent = t - lv.last_s if lv.last_s is not None else math.inf
                self.say(f"gcs t={t_s:.2f}s: vehicle {sysid} link lost (silent {silent:.3f} s)")
            else:
                self.say(f"gcs t={t_s:.2f}s: vehicle {sysid} link up")
            for sink in self.link_sinks:
                sink(sysid, state, t)

    async def _command_mode(self, sysid: int, mode: int) -> None:
        try:
            await set_mode(self.link, self.waiter, sysid, mode)
            self.link.views[sysid].mode = int(mode)  # acknowledged; the next HEARTBEAT confirms
            self.say(f"gcs: vehicle {sysid} commanded to {ardupilot.mode_name(mode)}")
        except RequestError as exc:
            self.say(f"gcs: {exc}")

    def _on_decision(self, d: Any) -> None:
        self.say(f"gcs t={d.t_s:.2f}s: {d.kind}: {d.reason}")
        for sink in self.decision_sinks:
            sink(d)

    # ------------------------------------------------------------------------------ scenario
    def _run_actions(self, t_s: float) -> None:
        q = self._pending_actions
        while q and q[0].t_s <= t_s + 1e-9:
            act = q.popleft().action
            if isinstance(act, SetTopology):
                self.loop.set_topology(act.topology)
                self.say(f"gcs t={t_s:.2f}s: topology {act.topology.name}, eigenvalues "
                         f"{np.round(act.topology.eigenvalues(), 3).tolist()}")
            elif isinstance(act, InjectFault):
                origin = self._vehicle_time_at_start(act.sysid)
                self.spawn(self._write_params(act.sysid, sim_params.fault_params(act.fault, origin), t_s))
            elif isinstance(act, InjectSaturation):
                self.spawn(self._write_params(act.sysid, sim_params.saturation_params(act.saturation), t_s))
            elif isinstance(act, SetParam):
                self.spawn(self._write_params(act.sysid, [(act.name, act.value)], t_s))

    def _vehicle_time_at_start(self, sysid: int) -> float:
        off = self.link.views[sysid].time_offset_s
        if off is None or self.t0_mono is None:
            return 0.0
        return self.t0_mono + off

    async def _write_params(self, sysid: int, writes: list[tuple[str, float]], t_s: float) -> None:
        ok, err = await self.write_params(sysid, writes)
        if not ok:
            self.say(f"gcs t={t_s:.2f}s: {err}")

    # ------------------------------------------------------------------------------ results
    def result(self) -> dict[str, Any]:
        """The run's figures: tick statistics, link counters, and the record's ACE."""
        out: dict[str, Any] = {"ticks": self.stats.ticks, "late_ticks": self.stats.late,
                               "skipped_ticks": self.stats.skipped, "coasted_ticks": self.loop.coasted,
                               **self.stats.percentiles_ms(),
                               "link": self.link.counters.as_dict(),
                               "vehicle_errors": {str(k): v for k, v in self.vehicle_errors.items()},
                               "storage_errors": dict(self.storage_errors),
                               "event_log_errors": self._event_log_errors(),
                               "gate": {str(s): {"accepted": v.gate.accepted, "rejected": v.gate.rejected,
                                                 "reasons": dict(v.gate.reasons),
                                                 "duplicates": v.pin.duplicates}
                                        for s, v in self.link.views.items()},
                               "bus_bridge_errors": dict(self.bridge.errors) if self.bridge else {}}
        with contextlib.suppress(ValueError):
            window = self.scenario.window_s if self.scenario is not None else None
            out["ace"] = self.recorder.ace(self.cfg.fleet.sysids, window)
        return out
