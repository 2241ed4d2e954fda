"""Sysid routing between MAVLink endpoints of one process, and de-duplication, as mavlink-router does.

Routing rule (:func:`route_of`), for a message that arrived on endpoint ``own`` from address ``addr``:

* ``target_system`` set, not 0 and not ``own`` -> :attr:`Route.TARGETED`: hand it to the endpoint
  of that system, whatever socket it arrived on; if the process has no such system it stays
  with ``own``, which counts it as "wrong target";
* otherwise, from a fan-out sender (a merged-port tool that hears every endpoint, e.g. a GCS on a
  configured ``out``) -> :attr:`Route.BROADCAST`: ``own`` handles it and so does every other
  endpoint (a GCS HEARTBEAT feeds every vehicle's failsafe, a target-0 PARAM_REQUEST_LIST is
  answered by every vehicle). A message targeted at ``own`` itself takes this branch too: the
  others receive it and drop it as not theirs (counted as wrong target there);
* otherwise -> :attr:`Route.LOCAL`: for ``own`` only (a client on one vehicle's own port does not
  become a peer of the whole fleet by sending a broadcast).

:class:`Router` is what an endpoint asks its process (the fleet) to do with the first two;
:class:`SysidTable` is the process's table of endpoints by sysid plus its fan-out addresses.

:class:`Deduplicator`: "the same frame (same raw bytes) from the same source within a short window
is handled once". A tool on a merged port (pymavlink's ``udpin``, MAVProxy) sends every frame to
every vehicle address it has heard, so N copies of one command arrive on N sockets; the raw bytes
include the sender's sysid, compid and sequence number, so identical bytes within the window are
copies, and a repeated command (new sequence number) is not.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Iterable, Iterator
from typing import Generic, Protocol, TypeVar

from protocol.link.peers import Addr
from protocol.mavlink import mavlink2

__all__ = ["Deduplicator", "Route", "Router", "SysidTable", "route_of", "target_system_of"]

E = TypeVar("E")
E_contra = TypeVar("E_contra", contravariant=True)


class Route(enum.Enum):
    LOCAL = "local"
    TARGETED = "targeted"
    BROADCAST = "broadcast"


def target_system_of(msg: mavlink2.MAVLink_message) -> int | None:
    """The message's ``target_system`` field (None for messages without one, e.g. HEARTBEAT)."""
    return getattr(msg, "target_system", None)


def route_of(target_system: int | None, own_sysid: int, *, fans_out: bool) -> Route:
    """Where a message for ``target_system`` that arrived on endpoint ``own_sysid`` goes (module doc);
    ``fans_out``: its sender is a fan-out (merged-port) address."""
    if target_system is not None and target_system != 0 and target_system != own_sysid:
        return Route.TARGETED
    return Route.BROADCAST if fans_out else Route.LOCAL


class Router(Protocol[E_contra]):
    """What an endpoint (of type ``E``) asks its process about messages that are not only for itself."""

    def route_targeted(self, src: E_contra, msg: mavlink2.MAVLink_message, addr: Addr, t: float,
                       target: int) -> bool:
        """Deliver ``msg`` (arrived on ``src``) to the endpoint of ``target``; False if there is none."""
        ...

    def fans_out(self, addr: Addr) -> bool:
        """True when ``addr`` is a fan-out sender (its broadcasts go to every endpoint)."""
        ...

    def route_broadcast(self, src: E_contra, msg: mavlink2.MAVLink_message, addr: Addr, t: float) -> None:
        """Deliver an untargeted ``msg`` from a fan-out sender to every endpoint but ``src``."""
        ...


class SysidTable(Generic[E]):
    """Endpoints by sysid (in the order added) and the fan-out sender addresses."""

    __slots__ = ("_by_sysid", "_fan_out")

    def __init__(self, fan_out: Iterable[Addr] = ()) -> None:
        self._by_sysid: dict[int, E] = {}
        self._fan_out: frozenset[Addr] = frozenset(fan_out)

    def add(self, sysid: int, endpoint: E) -> None:
        if sysid in self._by_sysid:
            raise ValueError(f"sysid {sysid} is already routed")
        self._by_sysid[sysid] = endpoint

    def get(self, sysid: int) -> E | None:
        return self._by_sysid.get(sysid)

    def __len__(self) -> int:
        return len(self._by_sysid)

    def __iter__(self) -> Iterator[E]:
        return iter(self._by_sysid.values())

    def fans_out(self, addr: Addr) -> bool:
        return addr in self._fan_out

    def others(self, sysid: int) -> list[E]:
        """Every endpoint but the one of ``sysid`` (the receivers of a broadcast that arrived there)."""
        return [e for s, e in self._by_sysid.items() if s != sysid]

    def recipients(self, target_system: int | None, own_sysid: int, *,
                   fans_out: bool) -> tuple[Route, list[E]]:
        """:func:`route_of` plus the *other* endpoints that get the message: the target's (empty when
        the process has none: then it stays with ``own_sysid``), every other one for a broadcast."""
        route = route_of(target_system, own_sysid, fans_out=fans_out)
        if route is Route.TARGETED:
            assert target_system is not None
            dst = self._by_sysid.get(target_system)
            return route, [] if dst is None else [dst]
        if route is Route.BROADCAST:
            return route, self.others(own_sysid)
        return route, []


class Deduplicator:
    """Handles the same frame once within ``window_s`` (see the module doc).

    ``is_duplicate(frame, t_s)`` is False the first time a frame's bytes are seen (and remembers
    them) and True for the same bytes again within ``window_s`` seconds of that first sighting.
    Time is injected and must not go backwards. Memory: at most ``max_entries`` frames (the oldest
    forgotten first when full, so under a flood a copy may be handled twice, never a frame dropped).
    """

    __slots__ = ("_order", "_seen", "duplicates", "max_entries", "window_s")

    def __init__(self, window_s: float = 0.1, *, max_entries: int = 4096) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if max_entries < 1:
            raise ValueError(f"max_entries must be >= 1, got {max_entries}")
        self.window_s = window_s
        self.max_entries = max_entries
        self.duplicates = 0
        self._seen: dict[bytes, float] = {}  # frame -> time first seen
        self._order: deque[tuple[float, bytes]] = deque()

    def __len__(self) -> int:
        return len(self._seen)

    def is_duplicate(self, frame: bytes, t_s: float) -> bool:
        self._expire(t_s)
        key = bytes(frame)
        if key in self._seen:
            self.duplicates += 1
            return True
        if len(self._seen) >= self.max_entries:
            _, oldest = self._order.popleft()
            del self._seen[oldest]
        self._seen[key] = t_s
        self._order.append((t_s, key))
        return False

    def is_duplicate_msg(self, msg: mavlink2.MAVLink_message, t_s: float) -> bool:
        """:meth:`is_duplicate` of a parsed message's raw frame (``get_msgbuf()``)."""
        return self.is_duplicate(bytes(msg.get_msgbuf()), t_s)

    def _expire(self, t_s: float) -> None:
        order, seen, limit = self._order, self._seen, t_s - self.window_s
        while order and order[0][0] <= limit:
            _, key = order.popleft()
            del seen[key]
