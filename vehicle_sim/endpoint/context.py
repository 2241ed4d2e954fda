"""What the handler tables see of a vehicle's link: :class:`LinkContext`.

:mod:`~vehicle_sim.endpoint.handlers`, :mod:`~vehicle_sim.endpoint.commands` and
:mod:`~vehicle_sim.endpoint.param_protocol` are written against this Protocol, not against
:class:`~vehicle_sim.endpoint.link.VehicleLink`: the link imports them to build its dispatch table,
and they need none of it back, so the four modules no longer import each other in a circle. The link
satisfies the Protocol structurally (mypy checks it where the link passes itself to a handler).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Protocol

from protocol import mavlink as mav
from protocol.link.peers import Addr, Channel
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint.schedule import StreamSchedule
from vehicle_sim.endpoint.stats import EndpointStats
from vehicle_sim.model.vehicle import SimVehicle

__all__ = ["LinkContext", "ParamRequests"]


class ParamRequests(Protocol):
    """Pending PARAM_REQUEST_LIST replies (:class:`~vehicle_sim.endpoint.param_protocol.ParamListQueue`)."""

    def requesters(self) -> list[Addr]: ...

    def request(self, addr: Addr, count: int) -> None: ...

    def drop(self, addr: Addr) -> None: ...

    def pop(self, n: int, eligible: Callable[[Addr], bool] | None = None) -> list[tuple[Addr, int]]: ...


class LinkContext(Protocol):
    """One vehicle's link as its message and command handlers use it (and as a stream source:
    ``home``, ``stats``, ``load``, ``uid``, ``uid2``, ``wall_clock``)."""

    @property
    def vehicle(self) -> SimVehicle: ...

    @property
    def sysid(self) -> int: ...

    @property
    def home(self) -> mav.Home: ...

    @property
    def stats(self) -> EndpointStats: ...

    @property
    def schedule(self) -> StreamSchedule: ...

    @property
    def channels(self) -> Mapping[Addr, Channel]:
        """Every channel (outs first, then peers)."""
        ...

    @property
    def param_burst(self) -> int:
        """PARAM_VALUEs sent per physics step while a list is pending."""
        ...

    @property
    def param_queue(self) -> ParamRequests: ...

    @property
    def load(self) -> float:
        """Fraction of a physics period spent on this vehicle (SYS_STATUS.load)."""
        ...

    @property
    def uid(self) -> int: ...

    @property
    def uid2(self) -> list[int]: ...

    def wall_clock(self) -> float:
        """Unix time (s)."""
        ...

    def send_to(self, msg: ml.MAVLink_message, addrs: Iterable[Addr]) -> None: ...

    def reply(self, msg: ml.MAVLink_message, ch: Channel) -> None: ...

    def broadcast(self, msg: ml.MAVLink_message) -> None: ...

    def log_once(self, key: str) -> bool:
        """True the first time ``key`` is seen on this vehicle."""
        ...
