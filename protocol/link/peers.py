"""Who an endpoint talks to, and how well it hears them: the peer table and per-source link quality.

* :class:`PeerTable` -- the destinations of one endpoint (a "channel" each, as ArduPilot keeps
  per-serial-channel state): the configured ``outs`` (kept for ever) plus the peers that sent a
  valid message. Per-channel stream state (intervals a peer asked for, next deadlines) lives on
  :class:`Channel`. Admission policy (:meth:`PeerTable.admit`, issue 10 D3/D4):

  - a peer is *known* once it has been heard over at least ``establish_s`` (0.9 s: the second beat
    of a 1 Hz GCS HEARTBEAT) or has sent a valid signed frame; a known peer heard within
    ``protect_s`` (5 s) is never evicted by a newcomer, and the outs never are;
  - newcomers are rate-limited (a token bucket: ``new_peer_rate_hz`` per second, ``new_peer_burst``
    at once); a newcomer beyond the rate, or when every slot holds a protected peer, is refused
    (its message is dropped and counted). When the table is full an admitted newcomer replaces the
    least recently heard peer that is not known, else a known one silent for more than ``protect_s``;
    a signed newcomer is never rate-limited and may also replace an unsigned known peer;
  - *guarded* peers (not loopback, or every peer with ``guard = "all"``) that are not known yet get
    heartbeats only (see :attr:`Channel.limited`, applied by the endpoint's stream schedule) and are
    forgotten after ``probation_timeout_s`` (3 s) of silence; every other peer after ``peer_timeout_s``.
* :class:`LinkQuality` -- a receive tracker for one source (sysid, compid): last message time,
  receive rate over the last second, and frames lost from gaps in the MAVLink sequence number.

Pure: times are injected (seconds on any monotonic clock), nothing here reads a clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from protocol.net import is_loopback_host

__all__ = ["ESTABLISH_S", "GUARDS", "PROBATION_TIMEOUT_S", "PROTECT_S", "Addr", "Channel", "LinkQuality",
           "PeerTable"]

#: A UDP address (host, port).
Addr = tuple[str, int]

#: A peer heard over this long (s) is known (a 1 Hz GCS HEARTBEAT: at its second beat, with jitter).
ESTABLISH_S = 0.9
#: A known peer heard within this long (s) is never evicted by a newcomer.
PROTECT_S = 5.0
#: A guarded peer that is not known yet is forgotten after this long (s) of silence.
PROBATION_TIMEOUT_S = 3.0
#: Which peers the amplification guard applies to: not loopback ("remote"), all, or none ("off").
GUARDS = ("remote", "all", "off")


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
    first_seen_s: float = 0.0
    known: bool = False  # heard over ESTABLISH_S, or signed (see PeerTable)
    signed: bool = False  # sent a valid signed frame
    guarded: bool = False  # amplification guard: heartbeats only until known

    @property
    def limited(self) -> bool:
        """True while only heartbeats (and direct replies) go to this channel."""
        return self.guarded and not self.known


class PeerTable:
    """The channels of one endpoint: ``outs`` first (never evicted nor expired), then peers in the
    order they were first heard. :attr:`channels` is the live mapping (iterate it, do not edit it).
    The admission policy is in the module docstring; ``refused`` counts refused newcomers."""

    __slots__ = ("_tokens", "_tokens_t", "channels", "establish_s", "guard", "max_peers", "new_peer_burst",
                 "new_peer_rate_hz", "peer_timeout_s", "probation_timeout_s", "protect_s", "refused")

    def __init__(self, outs: Iterable[Addr] = (), *, max_peers: int = 8, peer_timeout_s: float = 30.0,
                 establish_s: float = ESTABLISH_S, protect_s: float = PROTECT_S,
                 new_peer_rate_hz: float = 10.0, new_peer_burst: int = 16,
                 probation_timeout_s: float = PROBATION_TIMEOUT_S, guard: str = "remote") -> None:
        if max_peers < 1:
            raise ValueError(f"max_peers must be >= 1, got {max_peers}")
        if not peer_timeout_s > 0:
            raise ValueError(f"peer_timeout_s must be > 0, got {peer_timeout_s}")
        if not (new_peer_rate_hz > 0 and new_peer_burst >= 1):
            raise ValueError(f"new peers need a rate > 0 and a burst >= 1, got {new_peer_rate_hz}, "
                             f"{new_peer_burst}")
        if guard not in GUARDS:
            raise ValueError(f"guard must be one of {GUARDS}, got {guard!r}")
        self.max_peers = max_peers
        self.peer_timeout_s = peer_timeout_s
        self.establish_s = establish_s
        self.protect_s = protect_s
        self.new_peer_rate_hz = new_peer_rate_hz
        self.new_peer_burst = new_peer_burst
        self.probation_timeout_s = probation_timeout_s
        self.guard = guard
        self.refused = 0
        self._tokens = float(new_peer_burst)
        self._tokens_t: float | None = None
        self.channels: dict[Addr, Channel] = {
            addr: Channel(addr, True, 0.0, known=True) for addr in outs}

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

    def is_guarded(self, addr: Addr) -> bool:
        return self.guard == "all" or (self.guard == "remote" and not is_loopback_host(addr[0]))

    def add(self, addr: Addr, t_s: float) -> tuple[Channel, Channel | None]:
        """A new peer heard at ``t_s`` (``addr`` must not be known), without the admission policy:
        (its channel, the peer evicted to make room or None: the one heard least recently)."""
        evicted = None
        peers = self.peers()
        if len(peers) >= self.max_peers:
            evicted = min(peers, key=lambda c: c.last_seen_s)
            del self.channels[evicted.addr]
        return self._new(addr, t_s, False), evicted

    def admit(self, addr: Addr, t_s: float, signed: bool = False) -> tuple[Channel | None, Channel | None]:
        """A newcomer ``addr`` (not in the table) heard at ``t_s``, under the admission policy:
        (its channel or None when refused, the peer it replaced or None)."""
        if not signed and not self._take_token(t_s):
            self.refused += 1
            return None, None
        evicted = None
        peers = self.peers()
        if len(peers) >= self.max_peers:
            evicted = self._victim(peers, t_s, signed)
            if evicted is None:
                self.refused += 1
                if not signed:
                    self._tokens += 1.0  # not admitted: the token is not spent
                return None, None
            del self.channels[evicted.addr]
        return self._new(addr, t_s, signed), evicted

    def can_admit(self, t_s: float) -> bool:
        """True when an unsigned newcomer at ``t_s`` would get past the rate limit (nothing consumed)."""
        tokens = self._tokens
        if self._tokens_t is not None and t_s > self._tokens_t:
            tokens = min(float(self.new_peer_burst), tokens + (t_s - self._tokens_t) * self.new_peer_rate_hz)
        return tokens >= 1.0

    def heard(self, ch: Channel, t_s: float, signed: bool = False) -> bool:
        """Record a valid message from ``ch`` at ``t_s``; True when this made the peer known."""
        ch.last_seen_s = t_s
        if signed:
            ch.signed = True
        if ch.known:
            return False
        if signed or t_s - ch.first_seen_s >= self.establish_s:
            ch.known = True
            return True
        return False

    def expire(self, t_s: float) -> list[Channel]:
        """Forget the peers silent for more than their timeout at ``t_s`` (``probation_timeout_s`` for a
        limited one, else ``peer_timeout_s``); the forgotten ones."""
        gone = [c for c in self.channels.values()
                if not c.is_out and t_s - c.last_seen_s > (
                    self.probation_timeout_s if c.limited else self.peer_timeout_s)]
        for c in gone:
            del self.channels[c.addr]
        return gone

    def _new(self, addr: Addr, t_s: float, signed: bool) -> Channel:
        ch = Channel(addr, False, t_s, first_seen_s=t_s, known=signed, signed=signed,
                     guarded=self.is_guarded(addr))
        self.channels[addr] = ch
        return ch

    def _take_token(self, t_s: float) -> bool:
        if self._tokens_t is not None and t_s > self._tokens_t:
            self._tokens = min(float(self.new_peer_burst),
                               self._tokens + (t_s - self._tokens_t) * self.new_peer_rate_hz)
        self._tokens_t = t_s if self._tokens_t is None else max(t_s, self._tokens_t)
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def _victim(self, peers: list[Channel], t_s: float, signed: bool) -> Channel | None:
        """The peer a newcomer replaces (None: every slot is protected)."""
        def protected(c: Channel) -> bool:
            return c.known and t_s - c.last_seen_s <= self.protect_s

        candidates = [c for c in peers if not c.known] or [c for c in peers if not protected(c)]
        if not candidates and signed:
            candidates = [c for c in peers if not c.signed]
        return min(candidates, key=lambda c: c.last_seen_s) if candidates else None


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
