"""The service's start-up and the fleet's position streams: wait until every configured vehicle has
been heard (HEARTBEAT and LOCAL_POSITION_NED, its link up), ask for the position stream at
``link.telemetry_hz``, and take a vehicle out of GUIDED back only with ``fleet.reacquire`` (a failsafe
is never silently overridden). While flying, a vehicle whose link lives but whose position stream
stopped gets it requested again."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Coroutine
from typing import Any

from gcs.links.fleet_link import FleetLink
from gcs.service.config import ServeConfig
from gcs.service.requests import MessageWaiter, RequestError, arm, set_message_interval, set_mode
from protocol import ardupilot

__all__ = ["FleetAcquisition", "ServiceError"]

log = logging.getLogger("gcs.service")

_MSG_LOCAL_POSITION_NED = 32


class ServiceError(RuntimeError):
    """The service cannot start or go on (the message says why and what to do)."""


class FleetAcquisition:
    """Owned by :class:`gcs.service.runner.LiveService`; ``spawn`` runs a coroutine in its background."""

    def __init__(self, cfg: ServeConfig, link: FleetLink, waiter: MessageWaiter, *,
                 say: Callable[[str], None], spawn: Callable[[Coroutine[Any, Any, None]], None],
                 clock: Callable[[], float]) -> None:
        self.cfg = cfg
        self.link = link
        self.waiter = waiter
        self.say = say
        self.spawn = spawn
        self.clock = clock
        self._stream_asked: dict[int, float] = {}

    async def acquire(self) -> str:
        """Until every vehicle is heard and in GUIDED; where they are (``sysid@host:port, ...``).
        :class:`ServiceError` after ``fleet.startup_timeout_s``, naming the missing and the not-GUIDED."""
        cfg = self.cfg
        deadline = self.clock() + cfg.fleet.startup_timeout_s
        views = self.link.views
        told: set[tuple[int, int]] = set()
        requested: set[int] = set()
        while True:
            # heard, a position, and the link layer's verdict up (its hysteresis passed): the first
            # tick must not see a vehicle that is still coming up as a lost one
            missing = [s for s, v in views.items()
                       if v.heartbeats == 0 or v.sample is None or not v.liveness.up]
            for s in views:
                if s not in missing and s not in requested:
                    requested.add(s)
                    self.spawn(self.ask_stream(s))
            not_guided = [s for s, v in views.items()
                          if s not in missing and v.mode != ardupilot.PlaneMode.GUIDED]
            if not missing and not not_guided:
                break
            if cfg.fleet.reacquire and not_guided:
                await asyncio.gather(*(self.reacquire(s) for s in not_guided))
                continue
            for s in not_guided:
                key = (s, int(views[s].mode or -1))
                if key not in told:
                    told.add(key)
                    self.say(f"gcs: vehicle {s} is in {views[s].mode_name}, not GUIDED: not flying it "
                             "(--reacquire takes it back)")
            if self.clock() > deadline:
                parts = []
                if missing:
                    parts.append(f"vehicles {missing} not heard on udp {self.cfg.link.listen} "
                                 "(is vehicle-sim --out pointing here?)")
                if not_guided:
                    parts.append("vehicles " + ", ".join(f"{s} ({views[s].mode_name})" for s in not_guided)
                                 + " not in GUIDED (pass --reacquire to take them back)")
                raise ServiceError(f"start-up timed out after {cfg.fleet.startup_timeout_s:g} s: "
                                   + "; ".join(parts))
            await asyncio.sleep(0.05)
        return ", ".join(f"{s}@{v.addr[0]}:{v.addr[1]}" for s, v in views.items() if v.addr)

    async def ask_stream(self, sysid: int) -> None:
        try:
            await set_message_interval(self.link, self.waiter, sysid, _MSG_LOCAL_POSITION_NED,
                                       self.cfg.link.telemetry_hz)
        except RequestError as exc:
            log.warning("%s", exc)

    async def reacquire(self, sysid: int) -> None:
        view = self.link.views[sysid]
        try:
            if not view.armed:
                await arm(self.link, self.waiter, sysid)
            await set_mode(self.link, self.waiter, sysid, int(ardupilot.PlaneMode.GUIDED))
            view.mode = int(ardupilot.PlaneMode.GUIDED)  # acknowledged; the next HEARTBEAT confirms
            self.say(f"gcs: vehicle {sysid} re-acquired in GUIDED")
        except RequestError as exc:
            self.say(f"gcs: vehicle {sysid}: {exc}")

    def keep_streams(self, now: float, silent_s: float = 1.0, every_s: float = 2.0) -> None:
        """Re-request the position stream (SET_MESSAGE_INTERVAL) of a vehicle whose link lives but
        whose LOCAL_POSITION_NED stopped for ``silent_s`` (a vehicle reboot, a tool that reset its
        intervals), at most every ``every_s``."""
        asked = self._stream_asked
        for s, v in self.link.views.items():
            sample = v.sample
            if (v.liveness.up and sample is not None and now - sample.rx_s > silent_s
                    and now - asked.get(s, -math.inf) > every_s):
                asked[s] = now
                self.say(f"gcs: vehicle {s}: no position for {now - sample.rx_s:.1f} s while its link "
                         "is up: position stream requested again")
                self.spawn(self.ask_stream(s))
