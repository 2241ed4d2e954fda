"""The fleet link's forwarding port, tool side: what a MAVLink tool (MAVProxy, QGC) sends back.

Each frame from the tool is de-duplicated (the same frame within 0.1 s is passed on once, the rule of
mavlink-router and of the fleet's merged port), reported as a ``tool_command`` event (one per tool per
period), dropped in read-only mode, and routed by ``target_system`` to that vehicle (``0``/none: to
every vehicle heard). The port decides; :class:`gcs.links.fleet_link.FleetLink` sends, from its main
socket, so the vehicles' replies come back to it and are mirrored in turn.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from gcs.links.link_counters import LinkCounters
from gcs.links.throttle import Throttle
from gcs.links.vehicle_view import VehicleView
from protocol.link import DatagramParser, Deduplicator, UdpEndpoint, target_system_of

__all__ = ["Addr", "ToolPort", "fmt_addr"]

Addr = tuple[str, int]

_TOOL_DEDUP_WINDOW_S = 0.1

#: (kind, reason, sysid, detail) -> None: how the port reports (the link's event sink)
Report = Callable[..., None]


def fmt_addr(addr: Addr | None) -> str:
    return "none" if addr is None else f"{addr[0]}:{addr[1]}"


@dataclass
class ToolPort:
    """The forwarding socket, its parser and the state of its rules (de-dup, event throttle)."""

    endpoint: UdpEndpoint
    addrs: list[Addr]  # where the mirror goes: the configured destinations only
    parser: DatagramParser
    throttle: Throttle
    dedup: Deduplicator = field(default_factory=lambda: Deduplicator(_TOOL_DEDUP_WINDOW_S))
    counters: LinkCounters = field(default_factory=lambda: LinkCounters())

    def route(self, data: bytes, addr: Addr, t: float, views: dict[int, VehicleView], read_only: bool,
              st: LinkCounters, report: Report) -> Iterator[tuple[bytes, list[Addr]]]:
        """The frames of one datagram from ``addr`` to pass on, each with its vehicles' addresses
        (counted in the link's counters ``st``; yielded one at a time, sent before the next is read)."""
        # the mirror stays on the configured destinations: a datagram from any local sender must not
        # move it (that was a way to take the tool's telemetry)
        for msg in self.parser.parse(data):
            frame = bytes(msg.get_msgbuf())
            if self.dedup.is_duplicate(frame, t):
                st.from_tool_duplicates += 1
                continue
            target = target_system_of(msg)
            self._tool_event(addr, msg, target, t, views, read_only, report)
            if read_only:
                st.from_tool_dropped_read_only += 1
                continue
            if target in (None, 0):
                dests = [v.addr for v in views.values() if v.addr is not None]
            else:
                view = views.get(target)
                if view is None or view.addr is None:
                    st.from_tool_unroutable += 1
                    continue
                dests = [view.addr]
            st.from_tool += 1
            yield frame, dests

    def _tool_event(self, addr: Addr, msg: Any, target: int | None, t: float, views: dict[int, VehicleView],
                    read_only: bool, report: Report) -> None:
        n = self.throttle.hit(addr, t)
        if n is None:
            return
        what = msg.get_type()
        detail: dict[str, Any] = {"tool": fmt_addr(addr), "message": what, "target": target, "count": n,
                                  "read_only": read_only}
        if what == "PARAM_SET":
            pid = msg.param_id
            detail["param"] = (pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)
                               ).split("\x00", 1)[0][:16]
        elif what in ("COMMAND_LONG", "COMMAND_INT"):
            detail["command"] = int(msg.command)
        who = "every vehicle" if target in (None, 0) else f"vehicle {target}"
        report("tool_command", f"tool {fmt_addr(addr)}: {what} to {who}"
               + (f" (+{n - 1} more since the last report)" if n > 1 else "")
               + (" dropped: read-only forwarding port" if read_only else ""),
               target if target not in (None, 0) and target in views else None, **detail)
