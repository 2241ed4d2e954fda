"""Telemetry plausibility gate of one vehicle (pure: no I/O; time injected as arrival times, s).

An unsigned MAVLink link authenticates nothing, and even a signed vehicle can glitch: a
LOCAL_POSITION_NED is believed only when a fixed-wing could have flown it. Every sample is checked

* **bounds**: every field finite, position within ``max_abs_pos_m`` of the origin, horizontal speed
  at most ``airspeed_max_mps + wind_max_mps``, vertical speed at most ``vz_max_mps``;
* **consistency** with the last accepted sample over the interval ``dt`` of the vehicle's own clock
  (time_boot_ms), which may not run ahead of ours: no sample may arrive earlier (arrival minus vehicle
  time) than the least-delayed believed one, less ``clock_tol_s`` (a forged timestamp cannot stretch
  the interval; a late arrival -- network delay, a stalled sender or ground station draining a burst --
  is no reason to reject): the position must lie within
  ``0.5 a_max dt^2 + jitter_s v_max + jump_margin_m`` of the last one moved along its velocity, the
  velocity within ``a_max (dt + jitter_s) + vel_margin_mps`` of the last one;
* **persistence**: a rejected sample starts a candidate regime; later samples consistent with the
  candidate (the same checks) for ``persist_s`` make it believed (a real jump, e.g. a reset
  estimator or a rebooted vehicle); a sample consistent with the old track drops the candidate.
  A short burst of wrong positions (24 ms) therefore never reaches the law.

The verdict of each sample is returned; rejections are counted per reason and the gate becomes
``suspect`` when ``suspect_rejects`` rejections fall within ``suspect_window_s`` (cleared after a
window without one).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

__all__ = ["GateLimits", "GateVerdict", "TelemetryGate"]


@dataclass(frozen=True)
class GateLimits:
    """The envelope of a fixed-wing sample (defaults: the simulated airframe of vehicle_sim, whose
    largest turn is about 1 g and whose along-track acceleration lies in [-1, +3.5] m/s^2)."""

    airspeed_max_mps: float = 45.0  # the autopilot's AIRSPEED_MAX
    wind_max_mps: float = 15.0  # ground speed may exceed airspeed by the wind
    vz_max_mps: float = 20.0
    accel_max_mps2: float = 15.0  # 1.5 g: above the airframe's ~1 g turn, with margin
    max_abs_pos_m: float = 1.0e6  # 1000 km from the local origin: beyond any mission here
    jump_margin_m: float = 5.0  # position noise allowance
    vel_margin_mps: float = 3.0  # velocity noise allowance
    jitter_s: float = 0.05  # network/scheduling jitter of the arrival times
    clock_tol_s: float = 0.5  # vehicle clock vs ours over one interval
    persist_s: float = 0.5  # a new regime is believed after this long of consistent samples
    persist_min_samples: int = 3
    suspect_rejects: int = 10
    suspect_window_s: float = 5.0

    @property
    def speed_max_mps(self) -> float:
        return self.airspeed_max_mps + self.wind_max_mps


@dataclass(frozen=True)
class GateVerdict:
    """``accepted``: believe the sample; ``reason``: why not (``""`` when accepted); ``regime``: the
    sample was accepted as the start of a new persistent regime."""

    accepted: bool
    reason: str = ""
    regime: bool = False


_ACCEPT = GateVerdict(True)


@dataclass(frozen=True)
class _Track:
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    boot_s: float
    rx_s: float


@dataclass
class TelemetryGate:
    """Per-vehicle gate; ``check(pos, vel, time_boot_s, rx_s)`` for every LOCAL_POSITION_NED."""

    limits: GateLimits = field(default_factory=GateLimits)
    accepted: int = 0
    rejected: int = 0
    regimes: int = 0  # candidate regimes that persisted and were believed
    reasons: dict[str, int] = field(default_factory=dict)
    _track: _Track | None = None
    _cand: _Track | None = None
    _cand_first_rx: float = 0.0
    _cand_n: int = 0
    _recent: deque[float] = field(default_factory=deque)
    _min_offset: float | None = None  # smallest (arrival - vehicle time) of the believed samples, s
    _offset_rx: float = 0.0

    def suspect(self, now_s: float) -> bool:
        """``suspect_rejects`` rejections within the last ``suspect_window_s``."""
        self._expire(now_s)
        return len(self._recent) >= self.limits.suspect_rejects

    def _expire(self, now_s: float) -> None:
        r = self._recent
        lim = now_s - self.limits.suspect_window_s
        while r and r[0] < lim:
            r.popleft()

    def check(self, pos: tuple[float, float, float], vel: tuple[float, float, float], boot_s: float,
              rx_s: float) -> GateVerdict:
        why = self._bounds(pos, vel, boot_s)
        if why:
            return self._reject(why, rx_s)
        new = _Track(pos, vel, boot_s, rx_s)
        track = self._track
        if track is None:
            self._believe(new, reset=True)
            return _ACCEPT
        why = self._inconsistent(track, new)
        if not why:
            self._believe(new)
            self._cand = None
            return _ACCEPT
        cand = self._cand
        if cand is not None and not self._inconsistent(cand, new):
            self._cand = new
            self._cand_n += 1
            lim = self.limits
            if rx_s - self._cand_first_rx >= lim.persist_s and self._cand_n >= lim.persist_min_samples:
                self._believe(new, reset=True)  # a rebooted vehicle has another clock offset
                self._cand = None
                self.regimes += 1
                return GateVerdict(True, regime=True)
        else:
            self._cand, self._cand_first_rx, self._cand_n = new, rx_s, 1
        return self._reject(why, rx_s)

    def _believe(self, new: _Track, reset: bool = False) -> None:
        self._track = new
        self.accepted += 1
        off = new.rx_s - new.boot_s
        cur = self._min_offset
        if cur is None or reset:
            self._min_offset = off
        else:  # allowed to grow slowly (1 ms/s), so a drifting clock is followed
            self._min_offset = min(off, cur + 1e-3 * max(0.0, new.rx_s - self._offset_rx))
        self._offset_rx = new.rx_s

    def _reject(self, why: str, rx_s: float) -> GateVerdict:
        self.rejected += 1
        self.reasons[why] = self.reasons.get(why, 0) + 1
        self._recent.append(rx_s)
        self._expire(rx_s)
        return GateVerdict(False, why)

    def _bounds(self, pos: tuple[float, float, float], vel: tuple[float, float, float], boot_s: float) -> str:
        lim = self.limits
        for x in pos:
            if not math.isfinite(x) or abs(x) > lim.max_abs_pos_m:
                return "position_bounds"
        for v in vel:
            if not math.isfinite(v):
                return "speed_bounds"
        if math.hypot(vel[0], vel[1]) > lim.speed_max_mps or abs(vel[2]) > lim.vz_max_mps:
            return "speed_bounds"
        if not math.isfinite(boot_s):
            return "clock"
        return ""

    def _inconsistent(self, a: _Track, b: _Track) -> str:
        lim = self.limits
        dt = b.boot_s - a.boot_s
        # the vehicle's clock may not run ahead of ours: a sample may arrive late (network delay, a
        # stalled sender or ground station draining a burst) but never earlier than the least-delayed
        # sample seen (a forged time_boot would stretch the interval and re-date the sample)
        off = self._min_offset
        if dt < 0.0 or (off is not None and b.rx_s - b.boot_s < off - lim.clock_tol_s):
            return "clock"
        span = dt + lim.jitter_s
        amax = lim.accel_max_mps2
        dp = math.sqrt(sum((b.pos[i] - (a.pos[i] + a.vel[i] * dt)) ** 2 for i in range(3)))
        if dp > 0.5 * amax * span * span + lim.jitter_s * lim.speed_max_mps + lim.jump_margin_m:
            return "position_jump"
        dv = math.sqrt(sum((b.vel[i] - a.vel[i]) ** 2 for i in range(3)))
        if dv > amax * span + lim.vel_margin_mps:
            return "acceleration"
        return ""
