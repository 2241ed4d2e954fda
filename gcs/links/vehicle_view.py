"""What the ground station knows of one vehicle, updated from its MAVLink messages (no sockets).

Per vehicle: its address (learned from its traffic: routing by sysid), receive statistics (rate and
loss from sequence numbers, :class:`protocol.link.LinkQuality`), liveness with hysteresis
(:class:`gcs.links.liveness.Liveness`), the latest HEARTBEAT (mode, armed, system status), the latest
LOCAL_POSITION_NED sample with its arrival time, the applied actuator values where the vehicle reports
them (NAMED_VALUE_FLOAT THRUST/BETA), and the last COMMAND_ACK / PARAM_VALUE per command / name (the
service waits on those). Inbound messages are dispatched through a table; a message type the view does
not use is ignored.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs.links.liveness import Liveness
from protocol import ardupilot
from protocol.link import LinkQuality

__all__ = ["ClockOffset", "PositionSample", "VehicleView"]

Addr = tuple[str, int]

_SAFETY_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_MAV_STATE_CRITICAL = 5
_MODE_NAMES: dict[int, str] = {}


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

    @property
    def mode_name(self) -> str:
        m = self.mode
        if m is None:
            return "?"
        name = _MODE_NAMES.get(m)
        if name is None:  # the enum lookup costs microseconds: once per mode number, not per tick
            name = _MODE_NAMES[m] = ardupilot.mode_name(m)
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
    vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
    if not all(math.isfinite(float(x)) for x in vals):
        return  # never feed NaN into the observers
    tb = int(msg.time_boot_ms)
    taken = tb / 1000.0 + v.clock.update(tb / 1000.0, t_s)
    v.sample = PositionSample((float(msg.x), float(msg.y), float(msg.z)),
                              (float(msg.vx), float(msg.vy), float(msg.vz)), tb, t_s, taken)


def _named_value(v: VehicleView, msg: Any, t_s: float) -> None:
    name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
    v.actuators[name.split("\x00", 1)[0]] = float(msg.value)


def _command_ack(v: VehicleView, msg: Any, t_s: float) -> None:
    v.acks[int(msg.command)] = (int(msg.result), t_s)


def _param_value(v: VehicleView, msg: Any, t_s: float) -> None:
    pid = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
    v.params[pid.split("\x00", 1)[0]] = (float(msg.param_value), t_s)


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
