"""The fleet control port's ``push`` (a vehicle moved far off its slot, for ``gcs drills``)."""

from __future__ import annotations

import math

import pytest

from protocol import mavlink as mav
from vehicle_sim.config import build_config
from vehicle_sim.control_port import control_command
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.fleet import Fleet


def _fleet(count: int) -> Fleet:
    fleet = Fleet(build_config({"count": count, "base_port": 0, "outs": []}))
    for v in fleet.vehicles:
        fleet.links.append(VehicleLink(v, home=mav.DEFAULT_HOME, stream_rates_hz={}, send=lambda b, a: None))
        fleet.ports.append(0)
    return fleet


def test_push_moves_only_that_vehicle_by_the_offset_and_keeps_its_motion() -> None:
    fleet = _fleet(3)
    before = [lk.vehicle.state for lk in fleet.links]
    reply = control_command(fleet, "push 2 150 -40.5")
    after = [lk.vehicle.state for lk in fleet.links]
    assert reply == f"ok 2 {before[1].north_m + 150:.1f} {before[1].east_m - 40.5:.1f}"
    assert math.isclose(after[1].north_m - before[1].north_m, 150.0)
    assert math.isclose(after[1].east_m - before[1].east_m, -40.5)
    assert (after[1].speed_mps, after[1].psi_v_rad, after[1].alt_m) == \
        (before[1].speed_mps, before[1].psi_v_rad, before[1].alt_m)
    assert after[0] == before[0] and after[2] == before[2]
    # the pushed state is what the vehicle flies on from
    fleet.vehicles[1].step(fleet.vehicles[1].t_s + 0.01, 0.01)
    assert abs(fleet.vehicles[1].state.north_m - after[1].north_m) < 1.0


@pytest.mark.parametrize("line", ["push 9 1 1", "push 2 x 1", "push 2 1 nan", "push 2 1 6000", "push 2 1"])
def test_bad_push_is_an_error_line_and_moves_nothing(line: str) -> None:
    fleet = _fleet(3)
    before = [lk.vehicle.state for lk in fleet.links]
    assert control_command(fleet, line).startswith("error ")
    assert [lk.vehicle.state for lk in fleet.links] == before
