"""When each telemetry stream is due for each destination of one vehicle (pure, fleet time in s).

Stream rates are kept per channel (:class:`protocol.link.peers.Channel`), as ArduPilot keeps them
per serial channel: a MAVProxy asking for 4 Hz with REQUEST_DATA_STREAM does not slow the 50 Hz
position stream another GCS relies on. A channel's interval for a stream is its override
(SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM; ``inf`` = off) or the vehicle's default (from
``[telemetry]``). Deadlines lie on a grid per channel and stream (``next += interval``; a stream
that fell behind restarts at ``t + interval`` instead of bursting).

Amplification bound (issue 10 D4): a *limited* channel (:attr:`protocol.link.peers.Channel.limited`:
a guarded peer not known yet) gets the HEARTBEAT stream only; the rates it asked for are kept and
apply once it is known.

Phasing: a new stream's deadlines are offset per vehicle (:meth:`StreamSchedule.phase`) so a
fleet's telemetry load is even over the physics steps -- no burst of N position frames every other
step, nor of N HEARTBEAT/SYS_STATUS frames once a second; HEARTBEAT's first frame still goes out at
once, so a vehicle is detected without delay.

Cost: :meth:`StreamSchedule.collect` is called every physics step; it returns at once (O(1)) while
the earliest deadline over all channels (:attr:`StreamSchedule.next_due`) is in the future, and it
loops only over the streams some channel may be sending (:meth:`StreamSchedule.active_ids`).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping

from protocol.link.peers import Addr, Channel
from vehicle_sim.endpoint.streams import STREAM_IDS, STREAMS_BY_ID

__all__ = ["PHASE_SPREAD_STEPS", "StreamSchedule"]

#: New streams are phased per vehicle over at most this many physics steps.
PHASE_SPREAD_STEPS = 10
_HEARTBEAT = STREAM_IDS[0]
_EPS_S = 1e-6

assert STREAMS_BY_ID[_HEARTBEAT].name == "HEARTBEAT"


class StreamSchedule:
    """Per-channel stream deadlines of one vehicle (``sysid`` sets its phase; ``physics_dt_s`` the
    step the phases are multiples of). ``rates_hz``: default rate per message id (0 = off)."""

    def __init__(self, rates_hz: Mapping[int, float], *, physics_dt_s: float, sysid: int) -> None:
        self.dt = physics_dt_s
        self.sysid = sysid
        self.default_interval: dict[int, float] = {
            mid: (1.0 / hz if hz > 0 else math.inf) for mid, hz in rates_hz.items()
        }
        for mid in STREAM_IDS:
            self.default_interval.setdefault(mid, math.inf)
        #: Earliest stream deadline over all channels (-inf: recompute at the next collect).
        self.next_due = -math.inf
        self._active: tuple[int, ...] | None = None

    # ------------------------------------------------------------------------------ intervals

    def interval(self, ch: Channel, mid: int) -> float:
        """The interval (s; inf = off) of stream ``mid`` on channel ``ch``."""
        iv = ch.overrides.get(mid)
        return self.default_interval.get(mid, math.inf) if iv is None else iv

    def set_interval(self, ch: Channel, mid: int, interval_s: float | None, t: float) -> None:
        """Override ``mid`` on ``ch`` (None: back to the default, inf: off), restarting it now."""
        if interval_s is None:
            ch.overrides.pop(mid, None)
        else:
            ch.overrides[mid] = interval_s
        ch.due[mid] = t
        self.changed()

    def set_group_rate(self, ch: Channel, mids: Iterable[int], rate_hz: float, t: float) -> None:
        """REQUEST_DATA_STREAM: every stream of a group at ``rate_hz`` on ``ch`` (<= 0: off)."""
        for mid in mids:
            ch.overrides[mid] = (1.0 / rate_hz) if rate_hz > 0 else math.inf
            ch.due[mid] = t
        self.changed()

    def changed(self) -> None:
        """An override changed: recompute the active streams and the next deadline."""
        self.next_due = -math.inf
        self._active = None

    def channel_added(self) -> None:
        """A new channel starts its streams at the next step."""
        self.next_due = -math.inf

    def active_ids(self, channels: Collection[Channel]) -> tuple[int, ...]:
        """The streams with a finite interval by default or in some channel's overrides (a stale
        override of a forgotten channel only costs a skipped loop iteration), in STREAM_IDS order."""
        active = self._active
        if active is None:
            inf = math.inf
            active = self._active = tuple(
                mid for mid in STREAM_IDS if self.default_interval[mid] != inf
                or any(ch.overrides.get(mid, inf) != inf for ch in channels))
        return active

    def phase(self, iv: float) -> float:
        """Per-vehicle offset (s) of a new stream's deadlines: the vehicles of a fleet are spread
        over up to :data:`PHASE_SPREAD_STEPS` physics steps of the stream's interval."""
        steps = min(int(iv / self.dt + 1e-6), PHASE_SPREAD_STEPS) if math.isfinite(iv) else 0
        return ((self.sysid - 1) % steps) * self.dt if steps > 1 else 0.0

    # ------------------------------------------------------------------------------- deadlines

    def is_due(self, t: float) -> bool:
        """True when some stream may be due at ``t`` (then call :meth:`collect`)."""
        return t + _EPS_S >= self.next_due

    def collect(self, t: float, channels: Collection[Channel]) -> list[tuple[int, list[Addr]]]:
        """Advance the deadlines to ``t``: every stream due now with the addresses it is due for, in
        STREAM_IDS order (the frame order of a coalesced datagram)."""
        eps = _EPS_S
        inf = math.inf
        next_due = inf
        out: list[tuple[int, list[Addr]]] = []
        for mid in self.active_ids(channels):
            default = self.default_interval[mid]
            due_addrs: list[Addr] = []
            for ch in channels:
                iv = ch.overrides.get(mid, default)
                if iv == inf or (ch.guarded and not ch.known and mid != _HEARTBEAT):
                    continue
                due = ch.due
                nd = due.get(mid)
                if nd is None:  # a new stream: HEARTBEAT at once, then all on this vehicle's phase
                    phase = self.phase(iv)
                    nd = due[mid] = t - phase if mid == _HEARTBEAT else t + phase
                if t + eps >= nd:
                    due_addrs.append(ch.addr)
                    nd += iv
                    if nd <= t + eps:
                        nd = t + iv
                    due[mid] = nd
                if nd < next_due:
                    next_due = nd
            if due_addrs:
                out.append((mid, due_addrs))
        self.next_due = next_due
        return out
