"""The MAVLink link layer both sides run: vehicles (``vehicle_sim``) and the ground station (``gcs``).

One concept per module, all pure (injected time, no sockets) except the UDP shell:

* :mod:`~protocol.link.frames` -- datagram parsing and frame checks with counters (:class:`DatagramParser`,
  :class:`FrameCounters`), structural frame splitting;
* :mod:`~protocol.link.encoder` -- outgoing frames with sequence numbers and signing timestamps
  (:class:`Encoder`);
* :mod:`~protocol.link.signing` -- key files, the inbound signing policy, the replay record;
* :mod:`~protocol.link.peers` -- the peer/channel table (:class:`PeerTable`) and per-source receive
  quality (:class:`LinkQuality`: rate, age, loss from sequence numbers);
* :mod:`~protocol.link.router` -- sysid routing rules and fan-out (:func:`route_of`, :class:`SysidTable`),
  frame de-duplication (:class:`Deduplicator`);
* :mod:`~protocol.link.scheduler` -- the deadline scheduler of fixed-rate loops;
* :mod:`~protocol.link.tlog` -- the ``.tlog`` tap (:class:`TlogWriter`);
* :mod:`~protocol.link.udp` -- the asyncio datagram shell (:func:`open_udp`), the only module that
  imports asyncio; its names are re-exported here lazily, so importing the pure parts (``from
  protocol.link import DatagramParser``) does not load asyncio.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from protocol.link.encoder import Encoder
from protocol.link.frames import DatagramParser, FrameCounters, FrameCountersSnapshot, split_frames
from protocol.link.peers import Addr, Channel, LinkQuality, PeerTable
from protocol.link.router import Deduplicator, Route, Router, SysidTable, route_of, target_system_of
from protocol.link.scheduler import DeadlineScheduler
from protocol.link.signing import (
    ReplayRecord,
    SigningKeyError,
    SigningPolicy,
    Verdict,
    key_file_is_private,
    key_from_passphrase,
    load_key_file,
    parse_key,
)
from protocol.link.tlog import TlogWriter

if TYPE_CHECKING:
    from protocol.link.udp import UdpBindError, UdpCounters, UdpEndpoint, UdpStats, open_udp

__all__ = [
    "Addr",
    "Channel",
    "DatagramParser",
    "DeadlineScheduler",
    "Deduplicator",
    "Encoder",
    "FrameCounters",
    "FrameCountersSnapshot",
    "LinkQuality",
    "PeerTable",
    "ReplayRecord",
    "Route",
    "Router",
    "SigningKeyError",
    "SigningPolicy",
    "SysidTable",
    "TlogWriter",
    "UdpBindError",
    "UdpCounters",
    "UdpEndpoint",
    "UdpStats",
    "Verdict",
    "key_file_is_private",
    "key_from_passphrase",
    "load_key_file",
    "open_udp",
    "parse_key",
    "route_of",
    "split_frames",
    "target_system_of",
]

_UDP_NAMES = frozenset({"UdpBindError", "UdpCounters", "UdpEndpoint", "UdpStats", "open_udp"})


def __getattr__(name: str) -> Any:
    if name in _UDP_NAMES:
        from protocol.link import udp

        return getattr(udp, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
