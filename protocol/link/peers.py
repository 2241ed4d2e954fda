"""Who an endpoint talks to, and how well it hears them: the peer table and per-source link quality.

* :class:`PeerTable` -- the destinations of one endpoint (a "channel" each, as ArduPilot keeps
  per-serial-channel state): the configured ``outs`` (kept for ever) plus every peer that sent a
  valid message, forgotten after ``peer_timeout_s`` of silence; when ``max_peers`` peers are known,
  a new one replaces the one heard least recently. Per-channel stream state (intervals a peer
  asked for, next deadlines) lives on :class:`Channel`.
* :class:`LinkQuality` -- a receive tracker for one source (sysid, compid): last message time,
  receive rate over the last second, and frames lost from gaps in the MAVLink sequence number.

Pure: times are injected (seconds on any monotonic clock), nothing here reads a clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

__all__ = ["Addr", "Channel", "LinkQuality", "PeerTable"]

#: A UDP address (host, port).
Addr = tuple[str, int]


@dataclass(slots=True)
class Channel:
    """A destination: a configured ``out`` or a peer that sent to us; stream rates kept per channel."""

    addr: Addr
    is_out: bool
    last_seen_s: float
    overrides: dict[int, float] = field(default_factory=dict)  # msgid -> interval s (inf = off)
    due: dict[int, float] = field(default_factory=dict)  # msgid -> next deadline (s)
    src_sysid: int = 0  # of the last message heard from this address
    src_compid: int = 0


class PeerTable:
    """The channels of one endpoint: ``outs`` first (never evicted nor expired), then peers in the
    order they were first heard. :attr:`channels` is the live mapping (iterate it, do not edit it)."""

    __slots__ = ("channels", "max_peers", "peer_timeout_s")

    def __init__(self, outs: Iterable[Addr] = (), *, max_peers: int = 8,
                 peer_timeout_s: float = 30.0) -> None:
        if max_peers < 1:
            raise ValueError(f"max_peers must be >= 1, got {max_peers}")
        if not peer_timeout_s > 0:
            raise ValueError(f"peer_timeout_s must be > 0, got {peer_timeout_s}")
        self.max_peers = max_peers
        self.peer_timeout_s = peer_timeout_s
        self.channels: dict[Addr, Channel] = {addr: Channel(addr, True, 0.0) for addr in outs}

    def __len__(self) -> int:
        return len(self.channels)

    def __iter__(self) -> Iterator[Channel]:
        return iter(self.channels.values())

    def __contains__(self, addr: object) -> bool:
        return addr in self.channels

    def get(self, addr: Addr) -> Channel | None:
        return self.channels.get(addr)

    def peers(self) -> list[Channel]:
        """The channels that are not configured outs."""
        return [c for c in self.channels.values() if not c.is_out]

    def add(self, addr: Addr, t_s: float) -> tuple[Channel, Channel | None]:
        """A new peer heard at ``t_s`` (``addr`` must not be known): (its channel, the peer evicted
        to make room or None). The evicted peer is the one heard least recently."""
        evicted = None
        peers = self.peers()
        if len(peers) >= self.max_peers:
            evicted = min(peers, key=lambda c: c.last_seen_s)
            del self.channels[evicted.addr]
        ch = Channel(addr, False, t_s)
        self.channels[addr] = ch
        return ch, evicted

    def expire(self, t_s: float) -> list[Channel]:
        """Forget the peers silent for more than ``peer_timeout_s`` at ``t_s``; the forgotten ones."""
        gone = [c for c in self.channels.values()
                if not c.is_out and t_s - c.last_seen_s > self.peer_timeout_s]
        for c in gone:
            del self.channels[c.addr]
        return gone


class LinkQuality:
    """Receive statistics of one source (sysid, compid) from its messages' times and sequence numbers.

    Loss: the MAVLink sequence number (one counter per sender, mod 256) should grow by one per frame.
    A jump forward by ``g`` counts ``g - 1`` frames lost. A number up to ``reorder_window - 1``
    behind the newest is a late (reordered) frame -- it was counted lost when the jump passed it,
    so it is taken back -- or a duplicate (already seen: ignored, counted in :attr:`duplicates`).
    Anything further behind reads as a big forward jump (8 bits cannot tell the two apart). After
    ``resync_after_s`` without a message the sequence restarts without counting a loss: the silence
    is the outage (see :meth:`age_s`), and the number of frames lost in it is unknowable mod 256.

    ``rate_hz(t)`` counts the messages received in the ``window_s`` before ``t`` (duplicates
    excluded); memory is bounded by the rate times ``window_s``.
    """

    __slots__ = ("_arrivals", "_last_seq", "_seen", "_span", "duplicates", "last_seen_s", "lost",
                 "received", "reorder_window", "resync_after_s", "window_s")

    def __init__(self, *, window_s: float = 1.0, reorder_window: int = 64,
                 resync_after_s: float = 1.0) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if not 1 <= reorder_window <= 128:
            raise ValueError(f"reorder_window must be in 1..128, got {reorder_window}")
        if not resync_after_s > 0:
            raise ValueError(f"resync_after_s must be > 0, got {resync_after_s}")
        self.window_s = window_s
        self.reorder_window = reorder_window
        self.resync_after_s = resync_after_s
        #: Messages counted (each sequence number once), lost frames, duplicates ignored.
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        #: Time of the last message (None before the first).
        self.last_seen_s: float | None = None
        self._last_seq = -1
        self._seen = 0  # bit k: sequence number (last - k) mod 256 was received
        self._span = 0  # how many of those bits describe frames since the (re)start
        self._arrivals: deque[float] = deque()

    @property
    def loss_fraction(self) -> float:
        """lost / (received + lost); 0.0 before any message."""
        total = self.received + self.lost
        return self.lost / total if total else 0.0

    def age_s(self, t_s: float) -> float:
        """Seconds since the last message (inf before the first)."""
        return math.inf if self.last_seen_s is None else t_s - self.last_seen_s

    def rate_hz(self, t_s: float) -> float:
        """Messages per second over the ``window_s`` before ``t_s``."""
        self._prune(t_s)
        return len(self._arrivals) / self.window_s

    def on_message(self, t_s: float, seq: int) -> None:
        """One message with sequence number ``seq`` (0..255) received at ``t_s``."""
        seq &= 0xFF
        last = self._last_seq
        if last < 0 or self.last_seen_s is None or t_s - self.last_seen_s > self.resync_after_s:
            self._restart(seq)
        else:
            behind = (last - seq) & 0xFF  # 0: the newest again (bit 0 is always set)
            if behind < self.reorder_window:
                bit = 1 << behind
                if self._seen & bit:
                    self.duplicates += 1
                    self.last_seen_s = t_s
                    return
                self._seen |= bit
                if behind < self._span and self.lost > 0:
                    self.lost -= 1  # counted lost when the sequence jumped past it
            else:
                gap = (seq - last) & 0xFF
                self.lost += gap - 1
                mask = (1 << self.reorder_window) - 1
                self._seen = ((self._seen << gap) | 1) & mask
                self._span = min(self._span + gap, self.reorder_window)
                self._last_seq = seq
        self.received += 1
        self.last_seen_s = t_s
        self._arrivals.append(t_s)
        self._prune(t_s)

    def _restart(self, seq: int) -> None:
        self._last_seq = seq
        self._seen = 1
        self._span = 1

    def _prune(self, t_s: float) -> None:
        arrivals, start = self._arrivals, t_s - self.window_s
        while arrivals and arrivals[0] <= start:
            arrivals.popleft()
