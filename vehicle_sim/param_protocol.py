"""The MAVLink parameter protocol of a simulated vehicle: PARAM_REQUEST_LIST/READ, PARAM_SET.

* PARAM_REQUEST_LIST: every parameter as PARAM_VALUE (index order) to the requester, paced by the
  physics loop: :func:`pump` sends ``param_burst`` values per step (:class:`ParamListQueue`). A
  new request from the same address restarts its list (the rest of the old one is dropped).
* PARAM_REQUEST_READ: one PARAM_VALUE by name, or by index when ``param_index >= 0``; an unknown
  name or index gets no answer (as ArduPilot).
* PARAM_SET: validated by the vehicle's parameter table; the stored value -- changed or not --
  goes to every channel as PARAM_VALUE (ArduPilot echoes the current value); an unknown name is
  ignored.

Values are REAL32 or INT32 (``MAV_PARAM_TYPE``) as the table says, sent as float
(MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT / C_CAST semantics).
"""

from __future__ import annotations

import logging
from collections import deque
from typing import TYPE_CHECKING

from protocol.link.peers import Addr, Channel
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.params import ParamError, ParamStore

if TYPE_CHECKING:
    from vehicle_sim.link import VehicleLink

__all__ = ["ParamListQueue", "on_param_request_list", "on_param_request_read", "on_param_set", "param_value",
           "pump"]

log = logging.getLogger("vehicle_sim.params")


def param_id(raw: bytes | str) -> str:
    """A PARAM_* ``param_id`` (16 chars, NUL-padded, bytes or str) as a name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


def param_value(params: ParamStore, name: str) -> ml.MAVLink_param_value_message:
    """PARAM_VALUE of ``name`` (ParamError if unknown): value, type, count and index."""
    spec = params.spec(name)
    ptype = ml.MAV_PARAM_TYPE_INT32 if spec.is_int else ml.MAV_PARAM_TYPE_REAL32
    return ml.MAVLink_param_value_message(
        spec.name.encode("ascii"), float(params.get(spec.name)), ptype, params.count, params.index(spec.name),
    )


class ParamListQueue:
    """Pending PARAM_VALUE replies of list requests: (requester address, parameter index), in order."""

    __slots__ = ("_queue",)

    def __init__(self) -> None:
        self._queue: deque[tuple[Addr, int]] = deque()

    def __len__(self) -> int:
        return len(self._queue)

    def request(self, addr: Addr, count: int) -> None:
        """``addr`` wants the whole list (indices 0..count-1) after what is queued for others."""
        self._queue = deque(e for e in self._queue if e[0] != addr)
        self._queue.extend((addr, i) for i in range(count))

    def pop(self, n: int) -> list[tuple[Addr, int]]:
        """The next ``n`` (or fewer) pending replies."""
        q = self._queue
        return [q.popleft() for _ in range(min(n, len(q)))]


def on_param_request_list(link: VehicleLink, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    link.param_queue.request(ch.addr, link.vehicle.params.count)


def on_param_request_read(link: VehicleLink, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    params = link.vehicle.params
    try:
        name = params.name_at(msg.param_index) if msg.param_index >= 0 else param_id(msg.param_id)
        link.reply(param_value(params, name), ch)
    except ParamError:
        log.debug("vehicle %d: PARAM_REQUEST_READ for unknown %r/%d", link.sysid, param_id(msg.param_id),
                  msg.param_index)


def on_param_set(link: VehicleLink, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    name = param_id(msg.param_id)
    params = link.vehicle.params
    if name not in params:
        log.info("vehicle %d: PARAM_SET of unknown parameter %r ignored", link.sysid, name)
        return
    try:
        link.vehicle.set_param(name, float(msg.param_value), t)
    except ParamError as exc:
        log.info("vehicle %d: PARAM_SET rejected: %s", link.sysid, exc)
    # The stored value, changed or not, goes to every GCS (ArduPilot echoes the current value).
    link.broadcast(param_value(params, name))


def pump(link: VehicleLink) -> None:
    """Send the next ``param_burst`` values of pending lists (one physics step's share); a value for
    a requester that is no longer a channel is dropped."""
    params = link.vehicle.params
    for addr, i in link.param_queue.pop(link.param_burst):
        if addr in link.channels:
            link.send_to(param_value(params, params.name_at(i)), (addr,))
