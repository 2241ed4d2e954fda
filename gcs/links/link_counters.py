"""The fleet link's counters: what was received, rejected, sent, forwarded and dropped, and why."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from protocol.link import FrameCounters

__all__ = ["LinkCounters"]


@dataclass
class LinkCounters(FrameCounters):
    """Receive counters of the fleet endpoint (the frame checks of :class:`FrameCounters`) and ours."""

    rx_unknown_sysid: int = 0  # valid frames from a sysid that is not in the fleet (ignored)
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay: int = 0
    rx_dropped_overflow: int = 0
    rx_shed: int = 0  # datagrams from non-vehicle sources dropped under load (vehicle frames go first)
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0
    tx_no_address: int = 0  # a send to a vehicle not heard yet
    tx_dropped_backpressure: int = 0
    forwarded_to_tool: int = 0  # datagrams mirrored to the tool
    from_tool: int = 0  # frames the tool sent, passed to the fleet
    from_tool_duplicates: int = 0
    from_tool_unroutable: int = 0  # a target the fleet does not have
    from_tool_dropped_read_only: int = 0  # tool commands dropped by forward_read_only
    rx_duplicate_sysid: int = 0  # frames claiming a fleet sysid from an address that is not its pinned one
    address_moves: int = 0  # a pinned address moved (signed at once, or after the old one fell silent)
    rx_implausible: int = 0  # positions the gate rejected (never reached the law)
    tx_setpoints_clamped: int = 0  # setpoints moved onto the flyable envelope
    tx_setpoints_dropped: int = 0  # non-finite setpoints not sent
    tlog_errors: int = 0  # storage errors of the tlog (it stops at the first)
    event_errors: int = 0  # the event sink raised

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)
