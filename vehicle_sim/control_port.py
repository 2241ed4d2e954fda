"""The fleet's loopback text control port (UDP, not MAVLink): one command per datagram, one reply.

Commands (:func:`control_command`):

* ``ping`` -> ``pong``;
* ``set SYSID|* NAME VALUE`` -> ``ok SYSID NAME STORED[; ...]`` (a parameter, out of band);
* ``get SYSID NAME`` -> ``ok SYSID NAME VALUE``;
* ``restore [SYSID]`` -> ``ok [SYSID...]``: SIM_LINK_CUT = 0 for that vehicle (or every cut one);
  the restored sysids are listed (none: ``ok``);
* ``cut SYSID`` -> ``ok SYSID SIM_LINK_CUT 1``;
* ``push SYSID NORTH_M EAST_M`` -> ``ok SYSID N E``: move the vehicle by (NORTH_M, EAST_M) metres
  at once (heading, speed and mode kept; the new north/east position, m, in the reply) -- a drill
  for a vehicle far off its slot (``gcs drills``: a rejoin from 150 m off); each offset at most
  :data:`PUSH_MAX_M` in size;
* ``stats [PAGE]`` -> JSON of :meth:`vehicle_sim.endpoint.stats.FleetStats.page`: the fleet's counters, the
  counters summed over every vehicle (``totals``) and the per-vehicle counters of
  :data:`STATS_PER_PAGE` vehicles (sysid order), with ``page`` and ``pages``; ask ``stats 2`` ... for
  the rest of a large fleet;
* ``ports`` -> JSON of the ports.

Every reply fits one datagram of :data:`REPLY_MAX` bytes (a reply that would not is an error line,
never a cut JSON). Errors answer ``error <reason>`` -- also a SYSID that is not a fleet vehicle; a bad
command never stops the fleet. Datagrams from
non-loopback senders are ignored (the port binds 127.0.0.1 only). Example::

    printf 'stats\\n' | nc -u -w1 127.0.0.1 14560
"""

from __future__ import annotations

import asyncio
import json
import math
from typing import TYPE_CHECKING, Any

from protocol import mavlink as mav
from protocol.net import is_loopback_host
from vehicle_sim.model.dynamics import make_state
from vehicle_sim.model.params import ParamError

if TYPE_CHECKING:
    from vehicle_sim.endpoint.link import VehicleLink
    from vehicle_sim.fleet import Fleet

__all__ = ["PUSH_MAX_M", "REPLY_MAX", "STATS_PER_PAGE", "ControlError", "ControlProtocol", "control_command",
           "open_control_port"]

#: Largest reply (bytes): one datagram that every ``nc -u`` reads whole.
REPLY_MAX = 8192
#: Largest ``push`` offset per axis, m (a typo must not send a vehicle to the other side of the map).
PUSH_MAX_M = 5000.0
#: Vehicles per ``stats`` page (about 1.1 kB of counters each).
STATS_PER_PAGE = 5


class ControlError(ValueError):
    """A control command that cannot be carried out (its message is the reply's reason)."""


def _link(fleet: Fleet, word: str) -> VehicleLink:
    try:
        sysid = int(word)
    except ValueError:
        raise ControlError(f"bad sysid {word!r}") from None
    try:
        return fleet.link(sysid)
    except KeyError:
        raise ControlError(f"no vehicle with sysid {sysid}") from None


def _offset(word: str) -> float:
    try:
        v = float(word)
    except ValueError:
        raise ControlError(f"bad offset {word!r}") from None
    if not (math.isfinite(v) and abs(v) <= PUSH_MAX_M):
        raise ControlError(f"offset {word} m outside [-{PUSH_MAX_M:g}, {PUSH_MAX_M:g}]")
    return v


def control_command(fleet: Fleet, line: str) -> str:
    """The reply to one control command (see the module doc)."""
    try:
        reply = _command(fleet, line)
    except (ControlError, ParamError) as exc:
        return f"error {exc}"
    if len(reply.encode("utf-8")) > REPLY_MAX:
        return f"error reply of {len(reply.encode('utf-8'))} bytes does not fit a datagram"
    return reply


def _command(fleet: Fleet, line: str) -> str:
    words = line.split()
    if not words:
        return "error empty command"
    cmd, args = words[0].lower(), words[1:]
    if cmd == "ping":
        return "pong"
    if cmd == "stats" and len(args) <= 1:
        try:
            page = int(args[0]) if args else 1
            return json.dumps(fleet.collect_stats().page(page, STATS_PER_PAGE), separators=(",", ":"))
        except ValueError as exc:
            raise ControlError(str(exc)) from None
    if cmd == "ports":
        return json.dumps({"vehicles": dict(zip(fleet.sysids, fleet.ports, strict=False)),
                           "control": fleet.control_port})
    if cmd == "restore" and len(args) <= 1:
        sid = _link(fleet, args[0]).sysid if args else None
        return " ".join(["ok", *(str(s) for s in fleet.restore_links(sid))])
    if cmd == "cut" and len(args) == 1:
        lk = _link(fleet, args[0])
        lk.set_param_local(mav.SIM_LINK_CUT, 1.0, fleet.now())
        return f"ok {lk.sysid} {mav.SIM_LINK_CUT} 1"
    if cmd == "push" and len(args) == 3:
        lk = _link(fleet, args[0])
        dn, de = _offset(args[1]), _offset(args[2])
        st = lk.vehicle.state
        lk.vehicle.state = make_state(st.north_m + dn, st.east_m + de, st.alt_m, st.speed_mps, st.psi_v_rad)
        return f"ok {lk.sysid} {lk.vehicle.state.north_m:.1f} {lk.vehicle.state.east_m:.1f}"
    if cmd == "set" and len(args) == 3:
        targets = fleet.links if args[0] == "*" else [_link(fleet, args[0])]
        try:
            value = float(args[2])
        except ValueError:
            raise ControlError(f"bad value {args[2]!r}") from None
        out = []
        for lk in targets:
            v = lk.set_param_local(args[1], value, fleet.now())
            out.append(f"{lk.sysid} {lk.vehicle.params.spec(args[1]).name} {v:g}")
        return "ok " + "; ".join(out)
    if cmd == "get" and len(args) == 2:
        lk = _link(fleet, args[0])
        spec = lk.vehicle.params.spec(args[1])
        return f"ok {lk.sysid} {spec.name} {lk.vehicle.params.get(spec.name):g}"
    return f"error unknown command {line!r}"


class ControlProtocol(asyncio.DatagramProtocol):
    """The asyncio side of the control port: decode, :func:`control_command`, reply to the sender."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.transport is None or not is_loopback_host(addr[0]):
            return
        try:
            reply = control_command(self.fleet, data.decode("utf-8", errors="replace").strip())
        except Exception as exc:  # a bad command never stops the fleet
            reply = f"error {exc}"
        self.transport.sendto(reply.encode("utf-8"), addr)


async def open_control_port(fleet: Fleet, port: int) -> asyncio.DatagramTransport:
    """Bind the control port on 127.0.0.1 (port 0: ephemeral); OSError if it cannot be bound."""
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(lambda: ControlProtocol(fleet),
                                                       local_addr=("127.0.0.1", port))
    return transport
