"""The service's records as Zenoh payloads (gcs.service.bus_messages) and drills as SIM_* writes
(gcs.service.drills): pure functions, no zenoh, no sockets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs.control.topology import full, line
from gcs.security import DecisionKind, SecurityConfig, SecuritySchema, Status, TickObs, VehicleObs
from gcs.service import bus_messages as bm
from gcs.service.drills import drill_steps, fault_writes
from gcs.service.formation_loop import TickSnapshot, VehicleSnapshot
from protocol import ardupilot, messages
from protocol.commands import ClearDrill, FaultDrill, LinkLossDrill
from protocol.faults import FaultKind
from vehicle_sim.model.faults import FaultConfig
from vehicle_sim.model.params import ParamStore

FOLLOWERS = (2, 3, 4, 5)


def _schema() -> SecuritySchema:
    return SecuritySchema(SecurityConfig(leader_sysid=1, follower_sysids=FOLLOWERS, base=line(4), lam_lo=0.1,
                                         lam_hi=5.5, rejoin_after_s=2.0, arm_after_s=0.0))


def _obs(t: float, down: set[int]) -> TickObs:
    return TickObs(t, {s: VehicleObs(s, s not in down) for s in (1, *FOLLOWERS)}, 0.0)


def test_a_link_loss_decision_is_an_event_over_sysids_that_decodes_without_gcs() -> None:
    """Follower sysid 3 (node 2 of the line 1-2-3-4) is lost: the event's graphs name sysids, the lost
    vehicle is out of the 'after' graph, and the JSON decodes with protocol.messages alone."""
    s = _schema()
    assert s.tick(_obs(0.0, set())) == ()
    (d,) = s.tick(_obs(0.02, {3}))
    assert d.kind == DecisionKind.LINK_LOST and d.sysid == 3
    ev = bm.decision_event(d, unix_time_s=1.0e9)
    back = messages.decode(ev.to_json())
    assert isinstance(back, messages.EventMsg) and back.kind == "link_lost" and back.sysid == 3
    assert back.before is not None and back.after is not None
    assert sorted(map(tuple, back.before.edges)) == [(2, 3), (3, 4), (4, 5)]  # the line over sysids
    assert back.before.pinned == [2]
    assert all(3 not in e for e in back.after.edges) and back.after.lost == [3]
    assert (2, 4) in {tuple(e) for e in back.after.edges}  # bridged around the gap
    assert back.covered is True and back.eigenvalues == pytest.approx(list(d.eigenvalues))


def _snapshot() -> TickSnapshot:
    nan3 = (math.nan, math.nan, math.nan)
    vs = (
        VehicleSnapshot(1, "leader", Status.ACTIVE, True, 0.01, "GUIDED", True, False, True,
                        (1.0, 2.0, -100.0), (0.0, 31.4, 0.0), (1.0, 2.0), (0.0, 0.0)),
        VehicleSnapshot(2, "follower", Status.LOST, False, math.inf, "", False, False, False,
                        (0.0, 0.0, 0.0), nan3, (11.0, 12.0), (math.nan, 3.0)),
    )
    return TickSnapshot(2.5, 125, vs, full(1), math.nan, np.array([[0.5, 0.25], [math.inf, 1.0]]), False)


def test_state_and_ace_of_a_never_heard_vehicle_are_valid_json() -> None:
    """NaN/inf (a vehicle never heard, an unknown velocity) become None or 0: JSON has neither."""
    snap = _snapshot()
    leader, follower = bm.state_msgs("f", snap, 1.0e9)
    assert leader.link_age_s == pytest.approx(0.01) and leader.role == "leader" and leader.mode == "GUIDED"
    assert follower.link_age_s is None and follower.status == "LOST" and follower.mode == "UNKNOWN"
    assert follower.vel_ned_mps == (0.0, 0.0, 0.0) and follower.error_m == (0.0, 3.0)
    for msg in (leader, follower, bm.ace_msg(snap, 5.0, 20.0)):
        json.loads(msg.to_json())  # strict JSON
        assert messages.decode(msg.to_json()) == msg
    ace = bm.ace_msg(snap, 5.0, 20.0)
    assert ace.ace == 0.0 and ace.entries[1] == (0.5, 0.25) and ace.entries[2] == (0.0, 1.0)


def test_topology_message_maps_nodes_to_sysids() -> None:
    top = line(4).without(2)  # node 2 = sysid 3 out, not rewired
    msg = bm.topology_msg(3.0, 4, top, FOLLOWERS, lost=[3], isolated=[], eigenvalues=(1.0, 2.0, 3.0),
                          interval=(0.1, 5.5), covered=True, gamma=0.7)
    assert msg.follower_sysids == list(FOLLOWERS) and msg.lost == [3] and msg.epoch == 4
    assert msg.pinned == [2] and msg.edges == [(4, 5)]
    assert messages.decode(msg.to_json()) == msg


def _from_writes(writes: list[tuple[str, float]]) -> FaultConfig:
    params = ParamStore({})
    for name, value in writes:
        params.set(name, value)
    return FaultConfig.from_params(params, boot_s=0.0, now_s=0.0)


@pytest.mark.parametrize(("drill", "kind", "rates"), [
    (FaultDrill(sysid=2, type="constant", mu_p=0.5, mu_b=0.25), FaultKind.CONSTANT, (0.5, 0.25)),
    (FaultDrill(sysid=2, type="sincos", mu_p=0.9, mu_b=0.9, period_s=20.0), FaultKind.SINCOS, (0.9, 0.9)),
    (FaultDrill(sysid=2, type="failure"), FaultKind.FAILURE, (1.0, 1.0)),
])
def test_fault_drills_are_the_writes_the_vehicle_reads_back(drill: FaultDrill, kind: FaultKind,
                                                           rates: tuple[float, float]) -> None:
    """The vehicle's own parameter reader turns the drill's writes into the fault that was asked for."""
    cfg = _from_writes(fault_writes(drill, 0.0))
    assert cfg.fault.kind == kind and cfg.fault.rates == pytest.approx(rates)
    if kind == FaultKind.SINCOS:
        assert cfg.fault.half_period_s == pytest.approx(20.0)


def test_saturation_drill_uses_the_vehicle_bounds_unless_given() -> None:
    assert fault_writes(FaultDrill(sysid=2, type="saturation")) == [(ardupilot.SIM_SAT_ENABLE, 1.0)]
    cfg = _from_writes(fault_writes(FaultDrill(sysid=2, type="saturation", p_max_n=30.0, beta_max_rad=0.5)))
    assert cfg.saturation is not None and cfg.saturation.hi == pytest.approx((30.0, 0.5))


def test_drill_steps_time_order_and_self_ending_link_cut() -> None:
    (cut,) = drill_steps(LinkLossDrill(sysid=5, at_s=2.0, duration_s=8.0))
    assert (cut.delay_s, cut.sysid, cut.writes) == (2.0, 5, ((ardupilot.SIM_LINK_CUT_S, 8.0),))
    on, off = drill_steps(FaultDrill(sysid=4, type="sincos", mu_p=0.9, mu_b=0.9, period_s=20.0, at_s=1.0,
                                     duration_s=5.0))
    assert on.phase_origin and on.delay_s == 1.0 and on.writes[-1] == (ardupilot.SIM_FLT_TYPE, 2.0)
    assert off.delay_s == 6.0 and off.label == "fault_end" and (ardupilot.SIM_FLT_TYPE, 0.0) in off.writes
    (clear,) = drill_steps(ClearDrill(sysid=3))
    assert (ardupilot.SIM_LINK_CUT_S, 0.0) in clear.writes and clear.delay_s == 0.0


def test_the_topology_of_a_100_vehicle_full_graph_fits_the_payloads() -> None:
    """99 followers on the complete graph: 4,851 edges in the topology message and in an event."""
    top = full(99)
    followers = tuple(range(2, 101))
    msg = bm.topology_msg(1.0, 1, top, followers, lost=[], isolated=[], eigenvalues=(1.0,) * 99,
                          interval=(0.1, 120.0), covered=True, gamma=1.0)
    assert len(msg.edges) == 99 * 98 // 2
    assert messages.decode(msg.to_json()) == msg
    snap = bm.topology_snapshot(top, followers)
    assert len(snap.edges) == 4851


def test_a_publishing_error_never_reaches_the_tick() -> None:
    """The bridge's callbacks log and count their errors; the service's tick never sees them."""
    from types import SimpleNamespace

    from gcs.service.bus_bridge import BusBridge
    from gcs.service.config import build_serve_config

    svc = SimpleNamespace(cfg=build_serve_config({}), security=None)
    bridge = BusBridge(svc, None, None, wall_clock=lambda: 0.0)  # type: ignore[arg-type]
    bridge.on_tick(object())  # type: ignore[arg-type]  # not a snapshot: the hook fails inside
    bridge.on_link(2, "lost", 0.0)
    assert bridge.errors == {"tick": 1, "link": 1}
