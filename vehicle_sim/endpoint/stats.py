"""Counters of the simulated fleet: per vehicle (:class:`EndpointStats`) and for the whole fleet.

Every counter is monotonic. They are reported by the control port's ``stats`` command (JSON of
:meth:`FleetStats.as_dict`), in the final stats line of ``vehicle-sim``, and partly on the wire
(SYS_STATUS ``drop_rate_comm`` and ``errors_comm`` from the receive counters).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from protocol.link.frames import FrameCounters

__all__ = ["EndpointStats", "FleetStats"]


@dataclass
class EndpointStats(FrameCounters):
    """Per-vehicle counters (all monotonic): the frame counters of its socket, then the vehicle's.

    ``rx_messages`` counts the messages accepted by the vehicle (after the signing policy, including
    those routed to it), ``rx_invalid_datagrams`` the datagrams of which it accepted none."""

    rx_wrong_target: int = 0
    rx_routed_in: int = 0  # messages for this vehicle that arrived on another fleet vehicle's socket
    rx_routed_out: int = 0  # messages on this socket handed to other fleet vehicles (one per copy)
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay: int = 0
    rx_duplicates: int = 0  # the same frame from the same source within 0.1 s, handled once (merged port)
    rx_peer_refused: int = 0  # messages of newcomers refused by the peer table (rate limit, table full)
    rx_heartbeat_unsigned: int = 0  # unsigned HEARTBEATs not fed to the GCS failsafe (key set)
    rx_dropped_overflow: int = 0  # receive queue full
    rx_dropped_link_cut: int = 0
    rx_unhandled: int = 0
    handler_errors: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_dropped_link_cut: int = 0
    tx_dropped_backpressure: int = 0
    tx_errors: int = 0
    step_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)

    @property
    def rx_rejected(self) -> int:
        return (self.rx_bad_data + self.rx_bad_crc + self.rx_truncated + self.rx_mavlink1
                + self.rx_unknown_msgid + self.rx_unsigned_rejected + self.rx_bad_signature + self.rx_replay)

    def summary(self) -> str:
        return (f"rx={self.rx_messages}/{self.rx_datagrams}dg bad={self.rx_invalid_datagrams}dg"
                f" crc={self.rx_bad_crc} v1={self.rx_mavlink1} junk={self.rx_bad_data}"
                f" target={self.rx_wrong_target} unsigned={self.rx_unsigned_rejected}"
                f" badsig={self.rx_bad_signature} overflow={self.rx_dropped_overflow}"
                f" cut_in={self.rx_dropped_link_cut} tx={self.tx_messages} cut_out={self.tx_dropped_link_cut}"
                f" errors={self.handler_errors + self.step_errors}")


@dataclass
class FleetStats:
    """The fleet's counters: its physics scheduler, routing, and every vehicle's :class:`EndpointStats`."""

    steps: int = 0
    late_steps: int = 0
    skipped_steps: int = 0
    max_lag_s: float = 0.0
    routed_messages: int = 0  # messages delivered to a vehicle from another vehicle's socket
    vehicles: dict[int, EndpointStats] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Every counter of the fleet and of every vehicle (one page of :meth:`page` with them all)."""
        return self.page(1, max(1, len(self.vehicles)))

    def totals(self) -> dict[str, int]:
        """Each vehicle counter summed over the fleet."""
        out: dict[str, int] = dict.fromkeys(EndpointStats().as_dict(), 0)
        for v in self.vehicles.values():
            for k, n in v.as_dict().items():
                out[k] += n
        return out

    def pages(self, per_page: int) -> int:
        return max(1, -(-len(self.vehicles) // per_page))

    def page(self, k: int, per_page: int) -> dict[str, Any]:
        """The fleet counters, the totals, and the vehicles of page ``k`` (1-based, ``per_page`` each,
        in sysid order); ValueError for a page out of range."""
        n = self.pages(per_page)
        if not 1 <= k <= n:
            raise ValueError(f"no stats page {k} (pages 1..{n})")
        sysids = sorted(self.vehicles)[(k - 1) * per_page:k * per_page]
        return {
            "steps": self.steps,
            "routed_messages": self.routed_messages,
            "late_steps": self.late_steps,
            "skipped_steps": self.skipped_steps,
            "max_lag_s": round(self.max_lag_s, 6),
            "page": k,
            "pages": n,
            "totals": self.totals(),
            "vehicles": {str(s): self.vehicles[s].as_dict() for s in sysids},
        }

    def summary(self) -> str:
        parts = [f"steps={self.steps} late={self.late_steps} skipped={self.skipped_steps}"
                 f" max_lag={self.max_lag_s * 1e3:.1f}ms routed={self.routed_messages}"]
        parts += [f"v{k}: {v.summary()}" for k, v in sorted(self.vehicles.items())]
        return " | ".join(parts)
