"""Inputs, actions and decisions of the security schema (frozen, plain, JSON-able).

Vehicles are named by MAVLink sysid at this boundary; topologies use node indices (leader = node 0,
follower k = ``SecurityConfig.follower_sysids[k - 1]``), as :class:`gcs.control.topology.Topology`
does. Every decision carries both so a subscriber can map one onto the other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from gcs.control.topology import Topology
from protocol.ardupilot import PlaneMode

__all__ = [
    "Action",
    "CommandMode",
    "Decision",
    "DecisionKind",
    "Reset",
    "ResyncReference",
    "Resynthesize",
    "SecurityCommandError",
    "SecurityConfigError",
    "SecurityInputError",
    "Status",
    "TickObs",
    "UseVirtualLeader",
    "VehicleObs",
    "action_to_dict",
]


class SecurityCommandError(ValueError):
    """An operator command (or a gain report) was refused; the schema's state is unchanged."""


class SecurityConfigError(ValueError):
    """A :class:`~gcs.security.config.SecurityConfig` field is out of range or inconsistent."""


class SecurityInputError(ValueError):
    """A tick or command carried an impossible time (non-finite, or earlier than the last one)."""


class Status(StrEnum):
    """Where a follower stands. ACTIVE: in the graph. LOST: removed because its link is down; it
    comes back by itself (``link_restored`` at once after a short loss, else a staged ``rejoin``
    once its link has been up for ``rejoin_after_s``). ISOLATED: removed by the fault rule or the
    operator; only an operator ``rejoin`` brings it back. REJOINING: pinned to the leader only (no
    neighbour hears it) until it is near its slot (``rejoin_complete``). PARKED: it left GUIDED while
    its link was up (operator, failsafe): out of the graph, not fought; an operator ``rejoin`` brings
    it back."""

    ACTIVE = "active"
    LOST = "lost"
    ISOLATED = "isolated"
    REJOINING = "rejoining"
    PARKED = "parked"


class DecisionKind(StrEnum):
    LINK_LOST = "link_lost"
    REJOIN = "rejoin"
    ISOLATE = "isolate"
    DENSIFY = "densify"
    SET_TOPOLOGY = "set_topology"
    OPERATOR_ISOLATE = "operator_isolate"
    OPERATOR_REJOIN = "operator_rejoin"
    LEADER_LOST = "leader_lost"
    LEADER_RESTORED = "leader_restored"
    GAIN_UPDATED = "gain_updated"
    GAIN_FAILED = "gain_failed"
    COMMON_MODE_OUTAGE = "common_mode_outage"
    MODE_CHANGE = "mode_change"
    LINK_RESTORED = "link_restored"
    REJOIN_COMPLETE = "rejoin_complete"


# ----------------------------------------------------------------------------------------- inputs


@dataclass(frozen=True, slots=True)
class VehicleObs:
    """One vehicle's state as the service sees it at a tick.

    ``link_up``: the link layer's verdict (with its own hysteresis). ``link_age_s``: s since the last
    valid message (the fleet-stall rule compares them; quoted in reasons). ``healthy``: link up, in
    GUIDED, no failsafe, finite state: a follower that is not healthy never completes a rejoin nor
    resumes after a short loss. ``error_m``: formation error (north, east) from its slot, m.
    ``ace_entry``: its x plus z squared-L2 entries over the sliding ACE window, m^2 s. ``mode``: the
    ArduPlane custom mode of its last HEARTBEAT (None: none yet); ``mode_age_s``: s since that
    HEARTBEAT (a mode older than the link's return is not evidence of the vehicle's mode now).
    ``failsafe``: the vehicle reports a failsafe (MAV_STATE_CRITICAL).
    """

    sysid: int
    link_up: bool
    link_age_s: float = 0.0
    healthy: bool = True
    error_m: tuple[float, float] = (0.0, 0.0)
    ace_entry: float = 0.0
    mode: int | None = int(PlaneMode.GUIDED)
    mode_age_s: float = 0.0
    failsafe: bool = False


@dataclass(frozen=True, slots=True)
class TickObs:
    """Everything the schema reads at one control tick. ``t_s``: the service's clock, s (non-
    decreasing). ``vehicles``: by sysid, leader included; a configured vehicle missing from it counts
    as link down; unknown sysids are ignored. ``ace``: the service's sliding-window ACE over all
    vehicles, m^2 s (quoted in reasons; the rules use the ACE over the vehicles still in the graph,
    see :meth:`gcs.security.schema.SecuritySchema.tick`). ``gap_s``: the ground station's own
    monotonic gap since its previous tick started, s (a stall of the service itself; 0 = unknown)."""

    t_s: float
    vehicles: Mapping[int, VehicleObs]
    ace: float | None = None
    gap_s: float = 0.0


# ---------------------------------------------------------------------------------------- actions


@dataclass(frozen=True, slots=True)
class CommandMode:
    """Command vehicle ``sysid`` into ArduPlane custom mode ``mode`` (MAV_CMD_DO_SET_MODE)."""

    sysid: int
    mode: int

    def to_dict(self) -> dict[str, Any]:
        try:
            name: str | None = PlaneMode(self.mode).name
        except ValueError:
            name = None
        return {"type": "command_mode", "sysid": self.sysid, "mode": self.mode, "mode_name": name}


@dataclass(frozen=True, slots=True)
class Resynthesize:
    """Run the gain synthesis on ``[lam_lo, lam_hi]`` off the tick, keep the current gain meanwhile,
    then report :meth:`~gcs.security.schema.SecuritySchema.gain_updated` or ``gain_failed``.
    A newer Resynthesize supersedes an older one still running."""

    lam_lo: float
    lam_hi: float

    def to_dict(self) -> dict[str, Any]:
        return {"type": "resynthesize", "lam_lo": self.lam_lo, "lam_hi": self.lam_hi}


@dataclass(frozen=True, slots=True)
class Reset:
    """Re-initialise follower ``sysid``'s observers from its measured state (it was out of the loop)."""

    sysid: int

    def to_dict(self) -> dict[str, Any]:
        return {"type": "reset", "sysid": self.sysid}


@dataclass(frozen=True, slots=True)
class UseVirtualLeader:
    """``on``: pin the followers to the reference trajectory instead of the leader's estimate."""

    on: bool

    def to_dict(self) -> dict[str, Any]:
        return {"type": "use_virtual_leader", "on": self.on}


@dataclass(frozen=True, slots=True)
class ResyncReference:
    """The leader is back: move the exosystem's phase to where the leader actually is (its measured
    position around the circle centre) and hand the followers from the virtual leader back to the
    leader's estimate over ``handback_s`` (a ramp of the offset between the two: no step)."""

    handback_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"type": "resync_reference", "handback_s": self.handback_s}


Action = CommandMode | Resynthesize | Reset | UseVirtualLeader | ResyncReference


def action_to_dict(a: Action) -> dict[str, Any]:
    return a.to_dict()


# --------------------------------------------------------------------------------------- decision


def _num(x: float | None) -> float | None:
    """JSON has no NaN/inf: non-finite numbers become None."""
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(frozen=True)
class Decision:
    """One transition of the schema, with everything needed to audit it.

    ``before``/``after``: the applied topology (node indices); ``eigenvalues``: of H after, active
    followers, ascending; ``covered``: all of them inside ``interval``, the certified interval of the
    installed gain at decision time; ``ace``: the ACE over the vehicles in the graph at that tick,
    m^2 s (None when unknown); ``epoch``: increments with every change of the applied graph;
    ``lost``/``isolated``/``rejoining``/``parked``: sysids in that state after the decision;
    ``detail``: kind-specific figures as plain scalars (``common_mode_outage``: ``source`` "gcs" or
    "fleet", ``length_s``, ``fallback``; ``mode_change``: ``mode``, ``mode_name``, ``commanded``).
    """

    t_s: float
    kind: DecisionKind
    reason: str
    sysid: int | None
    before: Topology
    after: Topology
    eigenvalues: tuple[float, ...]
    covered: bool
    interval: tuple[float, float]
    ace: float | None
    actions: tuple[Action, ...]
    epoch: int
    leader_sysid: int
    follower_sysids: tuple[int, ...]
    lost: tuple[int, ...] = ()
    isolated: tuple[int, ...] = ()
    virtual_leader: bool = False
    rejoining: tuple[int, ...] = ()
    parked: tuple[int, ...] = ()
    detail: Mapping[str, str | int | float | bool | None] = field(default_factory=dict)

    @property
    def changed(self) -> bool:
        """True when the applied graph changed (edges, pinning or removed set)."""
        b, a = self.before, self.after
        return (b.n, b.edges, b.pinned, b.isolated) != (a.n, a.edges, a.pinned, a.isolated)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able form (for the bus and the JSONL event log)."""
        return {
            "t_s": _num(self.t_s),
            "kind": self.kind.value,
            "reason": self.reason,
            "sysid": self.sysid,
            "before": self.before.to_dict(),
            "after": self.after.to_dict(),
            "changed": self.changed,
            "eigenvalues": [_num(e) for e in self.eigenvalues],
            "covered": self.covered,
            "interval": [_num(self.interval[0]), _num(self.interval[1])],
            "ace": _num(self.ace),
            "actions": [a.to_dict() for a in self.actions],
            "epoch": self.epoch,
            "leader_sysid": self.leader_sysid,
            "follower_sysids": list(self.follower_sysids),
            "lost": list(self.lost),
            "isolated": list(self.isolated),
            "virtual_leader": self.virtual_leader,
            "rejoining": list(self.rejoining),
            "parked": list(self.parked),
            "detail": {k: _num(v) if isinstance(v, float) else v for k, v in self.detail.items()},
        }
