"""What the ground station knows of one vehicle, updated from its MAVLink messages (no sockets).

Per vehicle: its address (learned from its traffic: routing by sysid), receive statistics (rate and
loss from sequence numbers, :class:`protocol.link.LinkQuality`), liveness with hysteresis
(:class:`gcs.links.liveness.Liveness`), the latest HEARTBEAT (mode, armed, system status), the latest
LOCAL_POSITION_NED sample with its arrival time, the applied actuator values where the vehicle reports
them (NAMED_VALUE_FLOAT THRUST/BETA), and the last COMMAND_ACK / PARAM_VALUE per command / name (the
service waits on those). Inbound messages are dispatched through a table; a message type the view does
not use is ignored.

Nothing a vehicle sends can make the view unbounded or non-finite: every LOCAL_POSITION_NED goes
through the vehicle's :class:`gcs.links.gate.TelemetryGate` (a rejected sample is counted and never
becomes :attr:`VehicleView.sample`; a vehicle that keeps sending them is ``suspect``), non-finite
NAMED_VALUE_FLOAT/PARAM_VALUE values are dropped, and the per-name tables are capped.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs.links.gate import GateLimits, TelemetryGate
from gcs.links.liveness import Liveness
from gcs.links.pinning import AddressPin, PinLimits
from protocol import ardupilot
from protocol.link import LinkQuality

__all__ = ["ClockOffset", "PositionSample", "VehicleView"]

Addr = tuple[str, int]

_SAFETY_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_MAV_STATE_CRITICAL = 5
_MODE_NAMES: dict[int, str] = {}
_KNOWN_MODES = frozenset(int(m) for m in ardupilot.PlaneMode)
_MAX_NAMES = 64  # NAMED_VALUE_FLOAT names kept (a vehicle reports a handful)
_MAX_PARAMS = 1024  # PARAM_VALUE names kept
_MAX_ACKS = 256
_MAX_ABS_VALUE = 1.0e9  # a reported actuator or parameter beyond this is not one


@dataclass(frozen=True)
class PositionSample:
    """One LOCAL_POSITION_NED: NED position (m) and velocity (m/s), the vehicle's time_boot_ms, the ground
    station's clock when it arrived (``rx_s``) and when it was taken (``t_s``, on the same clock: the
    vehicle's time mapped with :class:`ClockOffset`), s."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    time_boot_ms: int
    rx_s: float
    t_s: float

    def extrapolated_ne(self, t_s: float) -> tuple[float, float]:
        """Horizontal position (north, east) moved with the sample's velocity to ``t_s``, m."""
        dt = t_s - self.t_s
        return (self.pos_ned_m[0] + self.vel_ned_mps[0] * dt, self.pos_ned_m[1] + self.vel_ned_mps[1] * dt)


class ClockOffset:
    """Ground-station time minus vehicle time, from the samples' arrival times: the smallest
    ``rx - time_boot`` seen (the least delayed sample), allowed to grow by ``drift_per_s`` per second so
    it follows a slowly drifting clock. Dating a sample by the vehicle's own time instead of its arrival
    keeps network jitter (0-20 ms at 31 m/s: up to 0.6 m) out of the position the observers get."""

    __slots__ = ("_last_rx", "drift_per_s", "offset_s")

    def __init__(self, drift_per_s: float = 1e-3) -> None:
        self.drift_per_s = drift_per_s
        self.offset_s: float | None = None
        self._last_rx: float | None = None

    def update(self, vehicle_t_s: float, rx_s: float) -> float:
        cand = rx_s - vehicle_t_s
        off = self.offset_s
        if off is None or self._last_rx is None or cand - off > 1.0:
            off = cand  # first sample, or the vehicle's clock restarted (a reboot): start again
        else:
            off = min(cand, off + self.drift_per_s * max(0.0, rx_s - self._last_rx))
        self.offset_s = off
        self._last_rx = rx_s
        return off


@dataclass
class VehicleView:
    """Mutable per-vehicle state of the fleet link; ``handle(msg, t_s)`` updates it."""

    sysid: int
    liveness: Liveness
    quality: LinkQuality = field(default_factory=LinkQuality)
    addr: Addr | None = None
    mode: int | None = None
    armed: bool = False
    system_status: int = 0
    heartbeats: int = 0
    sample: PositionSample | None = None
    actuators: dict[str, float] = field(default_factory=dict)
    acks: dict[int, tuple[int, float]] = field(default_factory=dict)  # command -> (result, t_s)
    params: dict[str, tuple[float, float]] = field(default_factory=dict)  # name -> (value, t_s)
    statustext: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=20))
    clock: ClockOffset = field(default_factory=ClockOffset)
    gate: TelemetryGate = field(default_factory=TelemetryGate)
    pin: AddressPin = field(default_factory=AddressPin)
    dropped_values: int = 0  # non-finite or out-of-range NAMED_VALUE_FLOAT/PARAM_VALUE, or a full table
    #: set by the link while the gate finds the vehicle suspect (an ``implausible_telemetry`` event went out)
    implausible: bool = False

    @classmethod
    def make(cls, sysid: int, liveness: Liveness, gate: GateLimits | None = None,
             pin: PinLimits | None = None) -> VehicleView:
        return cls(sysid, liveness, gate=TelemetryGate(gate or GateLimits()),
                   pin=AddressPin(pin or PinLimits()))

    def suspect(self, now_s: float) -> bool:
        """The gate rejected ``suspect_rejects`` samples within its window up to ``now_s``."""
        return self.gate.suspect(now_s)

    @property
    def mode_name(self) -> str:
        m = self.mode
        if m is None:
            return "?"
        name = _MODE_NAMES.get(m)
        if name is None:  # the enum lookup costs microseconds: once per mode number, not per tick
            name = ardupilot.mode_name(m)
            if m in _KNOWN_MODES:  # any uint32 can arrive: cache only the real modes (bounded)
                _MODE_NAMES[m] = name
        return name

    @property
    def failsafe(self) -> bool:
        """The vehicle reports MAV_STATE_CRITICAL (our vehicles: a failsafe is active)."""
        return self.system_status == _MAV_STATE_CRITICAL

    @property
    def time_offset_s(self) -> float | None:
        """Vehicle time minus ground-station time (s), from the samples' time_boot_ms (ms resolution)."""
        off = self.clock.offset_s
        return None if off is None else -off

    def handle(self, msg: Any, t_s: float) -> bool:
        """A valid message from this vehicle (any component), received at ``t_s``; True when it brought
        the link (back) up."""
        self.quality.on_message(t_s, msg.get_seq())
        came_up = self.liveness.on_message(t_s)
        fn = _HANDLERS.get(msg.get_type())
        if fn is not None:
            fn(self, msg, t_s)
        return came_up


def _heartbeat(v: VehicleView, msg: Any, t_s: float) -> None:
    if msg.get_srcComponent() != ardupilot.VEHICLE_COMPID:
        return  # a camera, gimbal or companion on the vehicle: not the autopilot
    v.mode = int(msg.custom_mode)
    v.armed = bool(msg.base_mode & _SAFETY_ARMED)
    v.system_status = int(msg.system_status)
    v.heartbeats += 1


def _local_position(v: VehicleView, msg: Any, t_s: float) -> None:
    pos = (float(msg.x), float(msg.y), float(msg.z))
    vel = (float(msg.vx), float(msg.vy), float(msg.vz))
    tb = int(msg.time_boot_ms)
    if not v.gate.check(pos, vel, tb / 1000.0, t_s).accepted:
        return  # never feed an impossible sample (or its clock) to the observers
    taken = tb / 1000.0 + v.clock.update(tb / 1000.0, t_s)
    v.sample = PositionSample(pos, vel, tb, t_s, taken)


def _value_ok(v: VehicleView, table: dict[Any, Any], key: Any, value: float, cap: int) -> bool:
    full = key not in table and len(table) >= cap
    if full or not (math.isfinite(value) and abs(value) <= _MAX_ABS_VALUE):
        v.dropped_values += 1
        return False
    return True


def _named_value(v: VehicleView, msg: Any, t_s: float) -> None:
    name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
    key, value = name.split("\x00", 1)[0], float(msg.value)
    if _value_ok(v, v.actuators, key, value, _MAX_NAMES):
        v.actuators[key] = value


def _command_ack(v: VehicleView, msg: Any, t_s: float) -> None:
    cmd = int(msg.command)
    if cmd in v.acks or len(v.acks) < _MAX_ACKS:
        v.acks[cmd] = (int(msg.result), t_s)


def _param_value(v: VehicleView, msg: Any, t_s: float) -> None:
    pid = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
    key, value = pid.split("\x00", 1)[0], float(msg.param_value)
    if _value_ok(v, v.params, key, value, _MAX_PARAMS):
        v.params[key] = (value, t_s)


def _statustext(v: VehicleView, msg: Any, t_s: float) -> None:
    text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else str(msg.text)
    v.statustext.append((t_s, int(msg.severity), text.split("\x00", 1)[0]))


_HANDLERS: dict[str, Callable[[VehicleView, Any, float], None]] = {
    "HEARTBEAT": _heartbeat,
    "LOCAL_POSITION_NED": _local_position,
    "NAMED_VALUE_FLOAT": _named_value,
    "COMMAND_ACK": _command_ack,
    "PARAM_VALUE": _param_value,
    "STATUSTEXT": _statustext,
}
