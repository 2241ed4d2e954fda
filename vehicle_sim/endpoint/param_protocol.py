"""The MAVLink parameter protocol of a simulated vehicle: PARAM_REQUEST_LIST/READ, PARAM_SET.

* PARAM_REQUEST_LIST: every parameter as PARAM_VALUE (index order) to the requester, paced by the
  physics loop: :func:`pump` sends ``param_burst`` values per step in all (:class:`ParamListQueue`),
  so parameter traffic costs a bounded time per step whatever the number of requests. The queue
  keeps *one position per requester* (a new request from the same address restarts its list), at most
  :data:`MAX_PENDING_LISTS` requesters (the oldest dropped first), and a requester's position is
  dropped with its channel (evicted or expired peer). A request costs O(1). Known requesters
  (:attr:`protocol.link.peers.Channel.known`: talking for a while, or signed) are served first, so
  strangers' requests cannot delay a GCS's list (issue 10 D1). A limited channel
  (a guarded peer not known yet, :attr:`protocol.link.peers.Channel.limited`) keeps its position
  but is served only once known (amplification bound, issue 10 D4).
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
from collections import OrderedDict
from collections.abc import Callable

from protocol.link.peers import Addr, Channel
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint.context import LinkContext
from vehicle_sim.model.params import ParamError, ParamStore

__all__ = ["MAX_PENDING_LISTS", "ParamListQueue", "on_param_request_list", "on_param_request_read",
           "on_param_set", "param_value", "pump"]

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


#: Requesters with a pending list at most (beyond it the oldest request is dropped).
MAX_PENDING_LISTS = 16


class ParamListQueue:
    """Pending PARAM_REQUEST_LIST replies: one position (next index, count) per requester address,
    served first requester first; a repeated request moves its requester to the back."""

    __slots__ = ("_pending", "max_lists")

    def __init__(self, max_lists: int = MAX_PENDING_LISTS) -> None:
        self.max_lists = max_lists
        self._pending: OrderedDict[Addr, list[int]] = OrderedDict()  # addr -> [next index, count]

    def __len__(self) -> int:
        """The number of PARAM_VALUEs still to send (O(requesters) <= max_lists)."""
        return sum(count - nxt for nxt, count in self._pending.values())

    def requesters(self) -> list[Addr]:
        return list(self._pending)

    def request(self, addr: Addr, count: int) -> None:
        """``addr`` wants the whole list (indices 0..count-1) after what is queued for others."""
        self._pending.pop(addr, None)
        if len(self._pending) >= self.max_lists:
            self._pending.popitem(last=False)
        if count > 0:
            self._pending[addr] = [0, count]

    def drop(self, addr: Addr) -> None:
        """Forget ``addr``'s pending list (its channel is gone)."""
        self._pending.pop(addr, None)

    def pop(self, n: int, eligible: Callable[[Addr], bool] | None = None) -> list[tuple[Addr, int]]:
        """The next ``n`` (or fewer) pending replies, of ``eligible`` requesters only (others wait)."""
        out: list[tuple[Addr, int]] = []
        done: list[Addr] = []
        for addr, pos in self._pending.items():
            if len(out) >= n:
                break
            if eligible is not None and not eligible(addr):
                continue
            take = min(n - len(out), pos[1] - pos[0])
            out += [(addr, i) for i in range(pos[0], pos[0] + take)]
            pos[0] += take
            if pos[0] >= pos[1]:
                done.append(addr)
        for addr in done:
            del self._pending[addr]
        return out


def on_param_request_list(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    link.param_queue.request(ch.addr, link.vehicle.params.count)


def on_param_request_read(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    params = link.vehicle.params
    try:
        name = params.name_at(msg.param_index) if msg.param_index >= 0 else param_id(msg.param_id)
        link.reply(param_value(params, name), ch)
    except ParamError:
        log.debug("vehicle %d: PARAM_REQUEST_READ for unknown %r/%d", link.sysid, param_id(msg.param_id),
                  msg.param_index)


def on_param_set(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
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


def pump(link: LinkContext) -> None:
    """Send the next ``param_burst`` values of pending lists (one physics step's share): known
    requesters first, then the others that are not limited; the list of a requester that is no longer
    a channel is dropped."""
    params, channels, queue = link.vehicle.params, link.channels, link.param_queue
    for addr in queue.requesters():
        if addr not in channels:
            queue.drop(addr)

    def known(addr: Addr) -> bool:
        ch = channels.get(addr)
        return ch is not None and ch.known

    def eligible(addr: Addr) -> bool:
        ch = channels.get(addr)
        return ch is not None and not ch.limited

    out = queue.pop(link.param_burst, known)  # known requesters (a GCS talking for a while) first
    if len(out) < link.param_burst:
        out += queue.pop(link.param_burst - len(out), eligible)
    for addr, i in out:
        link.send_to(param_value(params, params.name_at(i)), (addr,))
