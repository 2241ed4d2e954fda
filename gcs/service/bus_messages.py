"""The service's records as the Zenoh payloads of :mod:`protocol.messages` (pure: no zenoh, no I/O).

The graph inside the service is over Topology nodes (1..N, the leader is node 0); on the bus it is over
sysids, so that a subscriber never needs the node numbering: node ``k`` is ``follower_sysids[k - 1]``.
JSON has no NaN: an unknown number becomes ``None`` where the payload allows it, 0 otherwise (a
vehicle that never sent a position reports (0, 0, 0) with ``link_age_s = None``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from gcs.control.topology import Topology
from gcs.security import Decision
from gcs.service.formation_loop import TickSnapshot, VehicleSnapshot
from protocol.messages import AceMsg, EventMsg, LinkMsg, StateMsg, TopologyMsg, TopologySnapshot

__all__ = [
    "ace_msg",
    "decision_event",
    "finite",
    "link_msg",
    "service_event",
    "state_msgs",
    "topology_msg",
    "topology_snapshot",
]


def finite(x: float | None, default: float | None = None) -> float | None:
    """``x`` when it is a finite number, ``default`` otherwise (JSON has no NaN/inf)."""
    if x is None:
        return default
    x = float(x)
    return x if math.isfinite(x) else default


def _num(x: float) -> float:
    return float(finite(x, 0.0) or 0.0)


def _v2(v: Sequence[float]) -> tuple[float, float]:
    return (_num(v[0]), _num(v[1]))


def _v3(v: Sequence[float]) -> tuple[float, float, float]:
    return (_num(v[0]), _num(v[1]), _num(v[2]))


def _sysid_edges(top: Topology, followers: Sequence[int]) -> list[tuple[int, int]]:
    return [(followers[a - 1], followers[b - 1]) for a, b in top.edges]


def topology_snapshot(top: Topology, followers: Sequence[int], lost: Sequence[int] = (),
                      isolated: Sequence[int] = ()) -> TopologySnapshot:
    """``top`` (nodes) as sysids; ``lost``/``isolated`` are sysids already."""
    return TopologySnapshot(name=top.name[:64], edges=_sysid_edges(top, followers),
                            pinned=[followers[k - 1] for k in top.pinned], lost=sorted(lost),
                            isolated=sorted(isolated))


def state_msgs(formation_id: str, snap: TickSnapshot, unix_time_s: float) -> list[StateMsg]:
    """One :class:`StateMsg` per vehicle of the tick."""
    return [_state(formation_id, snap.t_s, v, unix_time_s) for v in snap.vehicles]


def _state(formation_id: str, t_s: float, v: VehicleSnapshot, unix_time_s: float) -> StateMsg:
    heard = math.isfinite(v.link_age_s)
    return StateMsg.model_validate({
        "formation_id": formation_id, "sysid": v.sysid, "role": v.role, "t_s": t_s,
        "unix_time_s": unix_time_s, "mode": v.mode or "UNKNOWN", "armed": bool(v.armed),
        "status": v.status.value, "link_up": bool(v.link_up),
        "link_age_s": max(0.0, v.link_age_s) if heard else None, "pos_ned_m": _v3(v.pos_ned_m),
        "vel_ned_mps": _v3(v.vel_ned_mps), "slot_ned_m": _v2(v.slot_ne_m), "error_m": _v2(v.error_m),
    })


def ace_msg(snap: TickSnapshot, window_s: float, threshold: float) -> AceMsg:
    """The sliding-window ACE of the tick and each vehicle's [x, z] entries."""
    entries = np.asarray(snap.ace_entries, dtype=float)
    return AceMsg(t_s=snap.t_s, window_s=window_s, ace=max(0.0, _num(snap.ace)),
                  threshold=threshold,
                  entries={v.sysid: _v2(entries[i]) for i, v in enumerate(snap.vehicles)})


def topology_msg(t_s: float, epoch: int, top: Topology, followers: Sequence[int], *, lost: Sequence[int],
                 isolated: Sequence[int], eigenvalues: Sequence[float], interval: tuple[float, float],
                 covered: bool, gamma: float | None) -> TopologyMsg:
    """The applied graph as sysids with its spectrum and the certified interval of the gain flown."""
    return TopologyMsg(
        t_s=t_s, epoch=epoch, name=top.name[:64], n_followers=len(followers),
        follower_sysids=list(followers), edges=_sysid_edges(top, followers),
        pinned=[followers[k - 1] for k in top.pinned], lost=sorted(lost), isolated=sorted(isolated),
        eigenvalues=[_num(e) for e in eigenvalues],
        certified_interval=(float(interval[0]), float(interval[1])), covered=bool(covered),
        gamma=finite(gamma),
    )


def link_msg(sysid: int, *, up: bool, age_s: float, rate_hz: float, loss_fraction: float,
             address: tuple[str, int] | None) -> LinkMsg:
    return LinkMsg(sysid=sysid, up=up, age_s=max(0.0, age_s) if math.isfinite(age_s) else None,
                   rate_hz=max(0.0, _num(rate_hz)), loss_fraction=min(1.0, max(0.0, _num(loss_fraction))),
                   address=f"{address[0]}:{address[1]}" if address else None)


def decision_event(d: Decision, unix_time_s: float) -> EventMsg:
    """A security decision as an event: reason, graph before/after (sysids), spectrum, coverage, ACE."""
    f = d.follower_sysids
    # the removed set before the decision is not in the Decision: the graph's isolated nodes carry it
    before_gone = [f[k - 1] for k in sorted(d.before.isolated)]
    before = topology_snapshot(d.before, f, isolated=before_gone)
    after = topology_snapshot(d.after, f, lost=d.lost, isolated=(*d.isolated, *d.parked))
    return EventMsg(
        t_s=d.t_s, unix_time_s=unix_time_s, kind=d.kind.value, reason=d.reason[:2000], sysid=d.sysid,
        epoch=d.epoch, before=before, after=after,
        eigenvalues=[_num(e) for e in d.eigenvalues], covered=d.covered,
        interval=(float(d.interval[0]), float(d.interval[1])),
        ace=None if d.ace is None else max(0.0, _num(d.ace)),
        actions=[_scalars(a.to_dict()) for a in d.actions],
        detail={**d.detail, "changed": d.changed, "virtual_leader": d.virtual_leader,
                "rejoining": list(d.rejoining), "parked": list(d.parked)},
    )


def service_event(kind: str, t_s: float, unix_time_s: float, reason: str, *, epoch: int,
                  sysid: int | None = None, **detail: Any) -> EventMsg:
    """A service-level event (life cycle, drills, commands, vehicles, the bus)."""
    return EventMsg(t_s=t_s, unix_time_s=unix_time_s, kind=kind, reason=reason[:2000], sysid=sysid,
                    epoch=epoch, detail={k: v for k, v in detail.items() if v is not None})


def _scalars(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if v is None or isinstance(v, str | int | float | bool)}
