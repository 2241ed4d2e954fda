"""The fleet's loopback text control port (UDP, not MAVLink): one command per datagram, one reply.

Commands (:func:`control_command`):

* ``ping`` -> ``pong``;
* ``set SYSID|* NAME VALUE`` -> ``ok SYSID NAME STORED[; ...]`` (a parameter, out of band);
* ``get SYSID NAME`` -> ``ok SYSID NAME VALUE``;
* ``restore [SYSID]`` -> ``ok SYSID...``: SIM_LINK_CUT = 0 for that vehicle (or every cut one);
* ``cut SYSID`` -> ``ok SYSID SIM_LINK_CUT 1``;
* ``stats`` -> JSON of :meth:`vehicle_sim.stats.FleetStats.as_dict`; ``ports`` -> JSON of the ports.

Errors answer ``error <reason>``; a bad command never stops the fleet. Datagrams from
non-loopback senders are ignored (the port binds 127.0.0.1 only). Example::

    printf 'stats\\n' | nc -u -w1 127.0.0.1 14560
"""

from __future__ import annotations

import asyncio
import json
from typing import TYPE_CHECKING, Any

from protocol import mavlink as mav
from protocol.net import is_loopback_host
from vehicle_sim.params import ParamError

if TYPE_CHECKING:
    from vehicle_sim.fleet import Fleet

__all__ = ["ControlProtocol", "control_command", "open_control_port"]

#: Replies are cut to fit one datagram.
REPLY_MAX = 65000


def control_command(fleet: Fleet, line: str) -> str:
    """The reply to one control command (see the module doc)."""
    words = line.split()
    if not words:
        return "error empty command"
    cmd = words[0].lower()
    if cmd == "ping":
        return "pong"
    if cmd == "stats":
        return json.dumps(fleet.collect_stats().as_dict())
    if cmd == "ports":
        return json.dumps({"vehicles": dict(zip(fleet.sysids, fleet.ports, strict=False)),
                           "control": fleet.control_port})
    if cmd == "restore":
        sid = int(words[1]) if len(words) > 1 else None
        return "ok " + " ".join(str(s) for s in fleet.restore_links(sid))
    if cmd == "cut" and len(words) == 2:
        lk = fleet.link(int(words[1]))
        lk.set_param_local(mav.SIM_LINK_CUT, 1.0, fleet.now())
        return f"ok {lk.sysid} {mav.SIM_LINK_CUT} 1"
    if cmd == "set" and len(words) == 4:
        targets = fleet.links if words[1] == "*" else [fleet.link(int(words[1]))]
        out = []
        for lk in targets:
            try:
                v = lk.set_param_local(words[2], float(words[3]), fleet.now())
            except ParamError as exc:
                return f"error {exc}"
            out.append(f"{lk.sysid} {lk.vehicle.params.spec(words[2]).name} {v:g}")
        return "ok " + "; ".join(out)
    if cmd == "get" and len(words) == 3:
        lk = fleet.link(int(words[1]))
        try:
            spec = lk.vehicle.params.spec(words[2])
        except ParamError as exc:
            return f"error {exc}"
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
        self.transport.sendto(reply.encode("utf-8")[:REPLY_MAX], addr)


async def open_control_port(fleet: Fleet, port: int) -> asyncio.DatagramTransport:
    """Bind the control port on 127.0.0.1 (port 0: ephemeral); OSError if it cannot be bound."""
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(lambda: ControlProtocol(fleet),
                                                       local_addr=("127.0.0.1", port))
    return transport
