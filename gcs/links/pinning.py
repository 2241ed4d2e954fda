"""Address pinning of one vehicle (pure: no sockets; time injected, s).

On an unsigned link a sysid is a claim anybody on the host can make. The ground station therefore
learns a vehicle's UDP address once (its first valid frame) and keeps it: frames claiming the sysid
from any other address are *not* the vehicle's (counted as duplicates, never fed to its view, never
a reason to send it setpoints elsewhere). The address moves only

* at once, for a frame whose signature was verified (a signed fleet proves who sent it), or
* after a consistent *position* stream from one new address (``switch_min_frames`` LOCAL_POSITION_NED
  frames over ``switch_min_span_s``, no gap longer than ``switch_silent_s``) while the pinned address
  has been silent for ``switch_silent_s`` (a vehicle restarted on another port). Heartbeats alone
  never count: a spoofer's heartbeats must not keep a cut vehicle "alive" nor take its setpoints.

Candidates are bounded (``max_candidates``, the oldest forgotten) so a flood from many ports costs
bounded memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["AddressPin", "PinLimits", "PinVerdict"]

Addr = tuple[str, int]


@dataclass(frozen=True)
class PinLimits:
    switch_silent_s: float = 1.0
    switch_min_frames: int = 10
    switch_min_span_s: float = 0.5
    max_candidates: int = 8


@dataclass(frozen=True)
class PinVerdict:
    """``accept``: the frame is the vehicle's; ``moved``: the pin moved to this address with it;
    ``duplicate``: the sysid was claimed from an address that is not the pinned one."""

    accept: bool
    moved: bool = False
    duplicate: bool = False


_ACCEPT = PinVerdict(True)
_DUP = PinVerdict(False, duplicate=True)


@dataclass
class _Cand:
    first_s: float
    last_s: float
    positions: int = 0
    last_pos_s: float = 0.0


@dataclass
class AddressPin:
    """``check(addr, t_s, position=..., signed=...)`` for every frame claiming the vehicle's sysid."""

    limits: PinLimits = field(default_factory=PinLimits)
    addr: Addr | None = None
    last_s: float | None = None  # the pinned address's last frame
    duplicates: int = 0
    moves: int = 0
    _cands: dict[Addr, _Cand] = field(default_factory=dict)

    def check(self, addr: Addr, t_s: float, *, position: bool = False, signed: bool = False) -> PinVerdict:
        if self.addr is None:
            self.addr, self.last_s = addr, t_s
            return _ACCEPT
        if addr == self.addr:
            self.last_s = t_s
            return _ACCEPT
        if signed:
            return self._move(addr, t_s)
        self.duplicates += 1
        lim = self.limits
        c = self._cands.get(addr)
        if c is None:
            if len(self._cands) >= lim.max_candidates:
                oldest = min(self._cands, key=lambda a: self._cands[a].last_s)
                del self._cands[oldest]
            c = self._cands[addr] = _Cand(t_s, t_s)
        if position:
            if c.positions == 0 or t_s - c.last_pos_s > lim.switch_silent_s:
                c.first_s, c.positions = t_s, 0  # a stream, not a frame now and then
            c.positions += 1
            c.last_pos_s = t_s
        c.last_s = t_s
        silent = t_s - (self.last_s if self.last_s is not None else t_s)
        if (silent >= lim.switch_silent_s and c.positions >= lim.switch_min_frames
                and t_s - c.first_s >= lim.switch_min_span_s):
            return self._move(addr, t_s)
        return _DUP

    def _move(self, addr: Addr, t_s: float) -> PinVerdict:
        self.addr, self.last_s = addr, t_s
        self._cands.clear()
        self.moves += 1
        return PinVerdict(True, moved=True)
