"""The simulated fleet in one asyncio process: a thin shell over protocol.link and VehicleLink.

:class:`Fleet` binds one UDP socket per vehicle (:func:`protocol.link.udp.open_udp`;
``base_port + i - 1`` on 127.0.0.1, port 0 = ephemeral, the chosen ports in :attr:`Fleet.ports`),
runs the physics loop on a :class:`protocol.link.scheduler.DeadlineScheduler` (100 Hz by default;
late steps counted, never ``sleep(dt)`` drift) and one receive task per vehicle in an
:class:`asyncio.TaskGroup` with bounded queues, routes messages between its vehicles (below),
applies the fleet file's scheduled faults (:class:`vehicle_sim.fault_schedule.FaultSchedule`),
serves the optional loopback control port (:mod:`vehicle_sim.control_port`) and closes every socket
in ``finally``. Each vehicle's MAVLink behaviour is its :class:`vehicle_sim.endpoint.link.VehicleLink`.

Hardening (issue 10): all vehicles share one signing :class:`protocol.link.signing.ReplayRecord`
(a frame accepted by one vehicle is a replay for the others, as ArduPilot shares one signing-streams
table between its channels); a receive task handles at most :attr:`Fleet.RX_BATCH` datagrams or
:attr:`Fleet.RX_SLICE_S` seconds before it yields, so a flood of datagrams cannot hold the physics
step past its deadline (the excess waits in the bounded queue, or is dropped and counted there).

Link cut (``SIM_LINK_CUT = 1``) is undone out of band only: a ``[[faults]]`` entry with
``restore_at_s`` in the fleet file, the control port (``restore 2`` / ``set 2 SIM_LINK_CUT 0``) or
SIGUSR1 to the process (restores every vehicle), see :meth:`Fleet.restore_links`.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

from protocol import mavlink as mav
from protocol.link.peers import Addr
from protocol.link.router import SysidTable
from protocol.link.scheduler import DeadlineScheduler
from protocol.link.signing import ReplayRecord
from protocol.link.udp import UdpBindError, UdpEndpoint, open_udp
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.config import FleetConfig
from vehicle_sim.control_port import open_control_port
from vehicle_sim.endpoint import streams
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.endpoint.stats import FleetStats
from vehicle_sim.fault_schedule import FaultSchedule
from vehicle_sim.model.params import ParamError, ParamStore
from vehicle_sim.model.vehicle import SimVehicle, line_formation

__all__ = ["Fleet", "FleetError"]

log = logging.getLogger("vehicle_sim.fleet")


class FleetError(RuntimeError):
    """The fleet could not start (e.g. a port already in use)."""


def _not_bound(data: bytes, addr: Addr) -> None:
    raise OSError("vehicle socket not bound yet")


class _Shutdown(Exception):
    pass


class Fleet:
    """The whole fleet in one asyncio process: see the module docstring.

    Routing (the fleet is one process, so it routes like mavlink-router / ArduPilot's MAVLink
    routing between its vehicles' sockets). A tool on the merged port (a configured ``out``, e.g.
    MAVProxy/QGC/MAVSDK listening on udpin 127.0.0.1:14550) hears every vehicle but replies only to
    the socket it heard last, so its messages land on arbitrary vehicles' sockets:

    * a message whose ``target_system`` is another fleet vehicle is delivered to that vehicle,
      whatever socket it arrived on (and whoever sent it), as if received on that vehicle's own
      link: its link cut and signing policy apply, the sender becomes (or refreshes) a peer of
      that vehicle -- no new channel, hence no duplicate stream, when the sender is already an
      ``out`` -- and the reply goes out from that vehicle's socket to the sender's address;
    * an untargeted message (no ``target_system``, e.g. a GCS HEARTBEAT, or ``target_system`` 0)
      from a merged-port sender (its address is a configured ``out``) is delivered to every
      vehicle, so GCS heartbeats over the merged port feed every vehicle's FS_GCS failsafe. A
      broadcast request (PARAM_REQUEST_LIST with target 0...) is then answered by every vehicle,
      as through a real router. Broadcasts from other senders (a client on one vehicle's own port)
      stay with that vehicle: a per-vehicle port does not turn its client into a fleet-wide peer;
    * a target that is not a fleet vehicle is counted ``rx_wrong_target`` on the receiving vehicle,
      and a datagram on a vehicle whose link is cut is dropped there (its radio is down);
    * a message from a merged-port sender targeted at the very vehicle whose socket it reached is
      handled there and also offered to the others, which drop it as not theirs (``rx_wrong_target``);
    * a merged-port tool (pymavlink ``udpin``, MAVProxy) sends each frame to every vehicle socket it
      has heard: each vehicle handles the same frame bytes from the same merged-port address once
      within 0.1 s (mavlink-router's de-duplication, :class:`protocol.link.router.Deduplicator`; the
      copies are counted ``rx_duplicates``), so one command gives one COMMAND_ACK.

    The rule itself is :func:`protocol.link.router.route_of`; the table of vehicles by sysid and of
    the merged-port addresses is a :class:`protocol.link.router.SysidTable`.

    Counted in :class:`EndpointStats` (``rx_routed_out`` on the receiving vehicle, ``rx_routed_in``
    on the target) and :attr:`FleetStats.routed_messages`.
    """

    RX_QUEUE = 4096
    RX_BATCH = 64
    RX_SLICE_S = 0.002
    TX_BUFFER_LIMIT = 1 << 20
    RCVBUF = 1 << 20

    def __init__(
        self,
        config: FleetConfig,
        *,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        sleep: Callable[[float], Awaitable[Any]] = asyncio.sleep,
        vehicles: list[SimVehicle] | None = None,
    ) -> None:
        self.config = config
        self.signing_key = signing_key
        self.clock = clock
        self.wall_clock = wall_clock
        self._sleep = sleep
        self.dt = 1.0 / float(config.physics_hz)
        self.home: mav.Home = config.home.to_home()
        self.vehicles = vehicles if vehicles is not None else self._make_vehicles()
        self.sysids = [int(v.sysid) for v in self.vehicles]
        self.faults = FaultSchedule(config.faults, self.sysids)
        self.links: list[VehicleLink] = []
        self.ports: list[int] = []
        self.control_port: int | None = None
        self.sched: DeadlineScheduler | None = None
        self.stats = FleetStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        #: The fleet's vehicles by sysid, and the merged-port (fan-out) addresses: the configured outs.
        self._table: SysidTable[VehicleLink] = SysidTable(config.out_addresses())
        #: One signing replay record for the whole fleet (issue 10 D5).
        self.replay = ReplayRecord()
        self._t0 = 0.0

    # -------------------------------------------------------------------------- set-up

    def _make_vehicles(self) -> list[SimVehicle]:
        cfg = self.config
        states = line_formation(cfg.count, spacing_m=cfg.formation.spacing_m,
                                heading_deg=cfg.formation.heading_deg,
                                offsets_xz_m=cfg.formation.offsets_ne_m)
        vehicles = []
        mode = mav.mode_from_name(cfg.formation.mode)
        for i, state in enumerate(states, start=1):
            overrides = {mav.SYSID_THISMAV: float(i)}
            if self.signing_key is not None:
                overrides[mav.SIGNING_REQUIRE] = 1.0
            overrides.update(cfg.params_for(i))
            v = SimVehicle(i, params=ParamStore(overrides), initial=state, t0_s=0.0)
            v.set_mode(mode, 0.0)
            if cfg.formation.armed:
                v.arm(True, 0.0)
            vehicles.append(v)
        return vehicles

    def stream_rates(self) -> dict[int, float]:
        """Default rate (Hz, 0 = off) per producible stream, from ``[telemetry]``."""
        return streams.default_rates_hz(self.config.telemetry)

    def now(self) -> float:
        """Fleet time (s since start) for inbound messages."""
        return self.clock() - self._t0

    # ------------------------------------------------------------------------- control

    def request_stop(self) -> None:
        """Thread-safe stop request."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)

    def link(self, sysid: int) -> VehicleLink:
        for lk in self.links:
            if lk.sysid == sysid:
                return lk
        raise KeyError(f"no vehicle with sysid {sysid}")

    def restore_links(self, sysid: int | None = None) -> list[int]:
        """Out-of-band restoration of cut links (SIGUSR1, control port): SIM_LINK_CUT = 0."""
        restored = []
        for lk in self.links:
            if (sysid is None or lk.sysid == sysid) and lk.link_cut:
                lk.set_param_local(mav.SIM_LINK_CUT, 0.0, self.now())
                restored.append(lk.sysid)
        if restored:
            log.warning("link restored out of band for vehicle(s) %s", restored)
        return restored

    # --------------------------------------------------------------------------- routing

    def route_targeted(self, src: VehicleLink, msg: ml.MAVLink_message, addr: Addr, t: float,
                       target: int) -> bool:
        """Deliver ``msg`` (arrived on ``src``'s socket) to fleet vehicle ``target``; False if none."""
        dst = self._table.get(target)
        if dst is None:
            return False
        src.stats.rx_routed_out += 1
        self.stats.routed_messages += 1
        dst.receive(msg, addr, t, routed=True)
        return True

    def fans_out(self, addr: Addr) -> bool:
        """True for a merged-port sender (its address is a configured ``out``)."""
        return self._table.fans_out(addr)

    def route_broadcast(self, src: VehicleLink, msg: ml.MAVLink_message, addr: Addr, t: float) -> None:
        """Deliver an untargeted ``msg`` from a merged-port sender to every other fleet vehicle."""
        for dst in self._table.others(src.sysid):
            src.stats.rx_routed_out += 1
            self.stats.routed_messages += 1
            dst.receive(msg, addr, t, routed=True)

    def collect_stats(self) -> FleetStats:
        s = self.stats
        if self.sched is not None:
            s.steps, s.late_steps = self.sched.steps, self.sched.late
            s.skipped_steps, s.max_lag_s = self.sched.skipped, self.sched.max_lag
        s.vehicles = {lk.sysid: lk.stats for lk in self.links}
        return s

    # ----------------------------------------------------------------------------- run

    async def run(self, stop: asyncio.Event | None = None,
                  on_ready: Callable[[Fleet], None] | None = None) -> FleetStats:
        """Bind, run until ``stop`` is set (or ``duration_s`` passes), close everything; stats."""
        cfg = self.config
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._stop = stop if stop is not None else asyncio.Event()
        outs = cfg.out_addresses()
        endpoints: list[UdpEndpoint] = []
        transports: list[asyncio.BaseTransport] = []
        frozen = False
        try:
            for i, vehicle in enumerate(self.vehicles, start=1):
                port = cfg.base_port + i - 1 if cfg.base_port else 0
                link = VehicleLink(
                    vehicle, home=self.home, stream_rates_hz=self.stream_rates(), send=_not_bound, outs=outs,
                    fleet_id=cfg.fleet_id, physics_dt_s=self.dt, signing_key=self.signing_key,
                    signing_strict=cfg.signing_strict, param_burst=cfg.telemetry.param_burst,
                    peer_timeout_s=cfg.peer_timeout_s, max_peers=cfg.max_peers, wall_clock=self.wall_clock,
                    link_id=i & 0xFF, coalesce=cfg.telemetry.coalesce, replay=self.replay,
                )
                try:
                    ep = await open_udp(cfg.bind, port, queue_size=self.RX_QUEUE, counters=link.stats,
                                        rcvbuf=self.RCVBUF, tx_buffer_limit=self.TX_BUFFER_LIMIT)
                except UdpBindError as exc:
                    raise FleetError(f"vehicle {i}: {exc}") from exc
                endpoints.append(ep)
                link.set_sender(ep.sendto, ep.can_send)
                link.router = self
                self._table.add(link.sysid, link)
                self.links.append(link)
                self.ports.append(ep.local_port)
            if cfg.control_port is not None:
                try:
                    ctl = await open_control_port(self, cfg.control_port)
                except OSError as exc:
                    raise FleetError(f"control port 127.0.0.1:{cfg.control_port}: {exc.strerror}") from exc
                transports.append(ctl)
                self.control_port = ctl.get_extra_info("sockname")[1]
            # The start-up objects (codec classes, vehicles, sockets) live as long as the fleet: moved
            # out of the collector's view, a full collection no longer walks them mid-run (a
            # multi-millisecond pause = late steps at 100 Hz). Undone in ``finally``.
            gc.collect()
            gc.freeze()
            frozen = True
            self.sched = DeadlineScheduler(self.dt, self.clock)
            self._t0 = self.sched.t0
            if on_ready is not None:
                on_ready(self)
            try:
                async with asyncio.TaskGroup() as tg:
                    for link, ep in zip(self.links, endpoints, strict=True):
                        tg.create_task(self._rx_loop(link, ep.queue), name=f"rx-{link.sysid}")
                    tg.create_task(self._stop_waiter(), name="stop")
                    # last: the receive tasks have reached their first await when it starts
                    tg.create_task(self._physics_loop(self.sched), name="physics")
            except* _Shutdown:
                pass
        finally:
            if frozen:
                gc.unfreeze()
            for ep in endpoints:
                ep.close()
            for tr in transports:
                tr.close()
            stats = self.collect_stats()
            log.info("fleet stopped: %s", stats.summary())
        return stats

    async def _stop_waiter(self) -> None:
        assert self._stop is not None
        duration = self.config.duration_s
        try:
            async with asyncio.timeout(duration):
                await self._stop.wait()
        except TimeoutError:
            pass
        raise _Shutdown

    async def _rx_loop(self, link: VehicleLink, q: asyncio.Queue[tuple[bytes, Addr]]) -> None:
        clock, batch, slice_s = self.clock, self.RX_BATCH, self.RX_SLICE_S
        while True:
            data, addr = await q.get()
            t_start = clock()
            link.handle_datagram(data, addr, t_start - self._t0)
            # drain without yielding per datagram, bounded in count and time (the physics comes first)
            for _ in range(batch):
                now = clock()
                if now - t_start > slice_s:
                    break
                try:
                    data, addr = q.get_nowait()
                except asyncio.QueueEmpty:
                    break
                link.handle_datagram(data, addr, now - self._t0)
            if not q.empty():
                await asyncio.sleep(0)

    async def _physics_loop(self, sched: DeadlineScheduler) -> None:
        sched.restart()
        self._t0 = sched.t0
        while True:
            delay = sched.delay()
            if delay > 0:
                await self._sleep(delay)
            else:
                await asyncio.sleep(0)  # let receive tasks run even when behind
            t = sched.sim_time_s
            self._apply_faults(t)
            for link in self.links:
                t_v = self.clock()
                link.tick(t)
                link.load = (self.clock() - t_v) / self.dt
            self.stats.steps += 1
            sched.step_done()

    def _apply_faults(self, t: float) -> None:
        if not len(self.faults):
            return
        for sysid, name, value, label in self.faults.due(t):
            try:
                lk = self.link(sysid)
                previous = lk.vehicle.params.get(name)
                stored = lk.set_param_local(name, value, t)
                self.faults.remember(label, sysid, previous)
                log.warning("t=%.2f vehicle %d: scheduled %s: %s = %g", t, sysid, label, name, stored)
            except (KeyError, ParamError) as exc:
                log.error("t=%.2f vehicle %d: scheduled %s of %s failed: %s", t, sysid, label, name, exc)
