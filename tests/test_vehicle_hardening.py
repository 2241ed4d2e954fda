"""Issue 10, D7-D11: crafted commands, parameters and setpoints over loopback (bounded, one fleet each).

Each test is named after its defect and failed on the code before the fix (see the vcmd note).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.mavlink import mavlink2 as ml
from tests.conftest import FleetThread, MavClient, ack_for

pytestmark = pytest.mark.timeout(60)

T = mav.PositionTargetTypemask
GUIDED = int(mav.PlaneMode.GUIDED)
FLAG = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
NAN, INF = math.nan, math.inf


def _setup(fleet_factory: Callable[..., FleetThread],
           client_factory: Callable[..., MavClient]) -> tuple[FleetThread, MavClient]:
    ft = fleet_factory()
    c = client_factory(ft.ports[0])
    c.heartbeat()
    c.wait_for("HEARTBEAT", timeout=5)
    return ft, c


def _cmd_long(c: MavClient, command: int, *params: float) -> Any:
    p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
    return c.request(ml.MAVLink_command_long_message(1, 1, command, 0, *p), ack_for(command))


def _cmd_int(c: MavClient, frame: int, command: int, x: int, y: int, z: float = 100.0,
             p1: float = 0, p2: float = 0) -> Any:
    msg = ml.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, 0, 0, x, y, z)
    return c.request(msg, ack_for(command))


def _vehicle_state(ft: FleetThread, fn: Callable[[Any], Any]) -> Any:
    return ft.call(lambda: fn(ft.fleet.links[0]))


def _poll(fn: Callable[[], Any], pred: Callable[[Any], bool], timeout: float = 3.0) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = fn()
        if pred(v):
            return v
        assert time.monotonic() < deadline, f"condition not met within {timeout} s (last {v!r})"
        time.sleep(0.02)


def _at_least(n0: int) -> Callable[[int], bool]:
    return lambda n: n >= n0


def test_d7_do_set_mode_nan_denied(fleet_factory: Any, client_factory: Any) -> None:
    """DO_SET_MODE with a NaN/inf param1 (or param2) is DENIED, and every other float-to-int
    conversion of the command table answers DENIED too (each command once: 16 commands)."""
    ft, c = _setup(fleet_factory, client_factory)
    for p1, p2 in ((NAN, GUIDED), (INF, GUIDED), (-INF, GUIDED), (FLAG, NAN), (FLAG, INF), (1e30, GUIDED)):
        ack = _cmd_long(c, ml.MAV_CMD_DO_SET_MODE, p1, p2)
        assert ack.result == ml.MAV_RESULT_DENIED, (p1, p2, ack)
    for command, params in (
        (ml.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1e5)),
        (ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_ATTITUDE, INF)),
        (ml.MAV_CMD_SET_MESSAGE_INTERVAL, (ml.MAVLINK_MSG_ID_ATTITUDE, 1e12)),
        (ml.MAV_CMD_GET_MESSAGE_INTERVAL, (INF,)),
        (ml.MAV_CMD_GET_MESSAGE_INTERVAL, (-1,)),
        (ml.MAV_CMD_REQUEST_MESSAGE, (NAN,)),
        (ml.MAV_CMD_REQUEST_MESSAGE, (-INF,)),
        (ml.MAV_CMD_DO_REPOSITION, (-1, INF, 0, 0, NAN, NAN, NAN)),
        (ml.MAV_CMD_DO_SET_HOME, (NAN,)),
    ):
        ack = _cmd_long(c, command, *params)
        assert ack.result == ml.MAV_RESULT_DENIED, (command, params, ack)
    # the fleet survived every one of them without a handler error, and still obeys
    assert _cmd_long(c, ml.MAV_CMD_DO_SET_MODE, FLAG, GUIDED).result == ml.MAV_RESULT_ACCEPTED
    assert _vehicle_state(ft, lambda lk: lk.stats.handler_errors) == 0


@pytest.mark.parametrize("name", ["SYSID_THISMAV", "FS_GCS_ENABL"])
def test_d8_param_set_int_nan_refused_and_echoed(fleet_factory: Any, client_factory: Any, name: str) -> None:
    """PARAM_SET of an integer parameter to NaN/+-inf: refused, the current value echoed."""
    ft, c = _setup(fleet_factory, client_factory)
    before = _vehicle_state(ft, lambda lk: lk.vehicle.params.get(name))
    for value in (NAN, INF, -INF):
        t0 = time.monotonic()
        c.set_param(1, name, value, ml.MAV_PARAM_TYPE_INT32)
        _, pv = c.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                           timeout=3, since=t0)
        assert pv.param_value == before, (value, pv)
    assert _vehicle_state(ft, lambda lk: lk.vehicle.params.get(name)) == before
    assert _vehicle_state(ft, lambda lk: lk.stats.handler_errors) == 0


def test_d9_do_reposition_out_of_range_denied(fleet_factory: Any, client_factory: Any) -> None:
    """DO_REPOSITION to lat 95 / lon 200 (COMMAND_LONG, degrees) or an out-of-range degE7
    (COMMAND_INT) is DENIED and the loiter target does not move."""
    ft, c = _setup(fleet_factory, client_factory)
    center = _vehicle_state(ft, lambda lk: lk.vehicle.autopilot.loiter_center_ne_m)
    for lat, lon in ((95.0, 0.0), (47.0, 200.0), (-90.5, 8.5), (47.0, -180.01), (473977418.0, 85455939.0)):
        ack = _cmd_long(c, ml.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, lat, lon, 100.0)
        assert ack.result == ml.MAV_RESULT_DENIED, (lat, lon, ack)
    for x, y in ((950_000_000, 0), (473_977_418, 2_000_000_000), (-900_000_001, 85_455_939)):
        ack = _cmd_int(c, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ml.MAV_CMD_DO_REPOSITION, x, y)
        assert ack.result == ml.MAV_RESULT_DENIED, (x, y, ack)
    assert _vehicle_state(ft, lambda lk: lk.vehicle.autopilot.loiter_center_ne_m) == center
    # an in-range COMMAND_LONG reposition (degrees) is still accepted and flown
    lat, lon, _ = mav.ned_to_global(mav.DEFAULT_HOME, 400.0, -200.0, 0.0)
    ack = _cmd_long(c, ml.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, lat, lon, 100.0)
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    n, e = _vehicle_state(ft, lambda lk: lk.vehicle.autopilot.loiter_center_ne_m)
    assert (n, e) == (pytest.approx(400.0, abs=0.5), pytest.approx(-200.0, abs=0.5))


def test_d10_global_int_setpoint_out_of_range_refused(fleet_factory: Any, client_factory: Any) -> None:
    """SET_POSITION_TARGET_GLOBAL_INT with lat 214.7 deg (or lon beyond 180 deg) is refused and
    counted in the vehicle's ``setpoints_rejected``; an in-range one is still accepted."""
    ft, c = _setup(fleet_factory, client_factory)
    mask = int(T.AX_IGNORE | T.AY_IGNORE | T.AZ_IGNORE | T.VX_IGNORE | T.VY_IGNORE | T.VZ_IGNORE
               | T.YAW_IGNORE | T.YAW_RATE_IGNORE)
    center = _vehicle_state(ft, lambda lk: lk.vehicle.autopilot.loiter_center_ne_m)
    bad = ((2_147_000_000, 85_455_939), (473_977_418, 1_900_000_000), (-910_000_000, 0))
    for lat_e7, lon_e7 in bad:
        c.send(ml.MAVLink_set_position_target_global_int_message(
            0, 1, 1, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, lat_e7, lon_e7, 100.0,
            0, 0, 0, 0, 0, 0, 0, 0))
    _poll(lambda: _vehicle_state(ft, lambda lk: lk.stats.setpoints_rejected), lambda n: n >= len(bad))
    assert _vehicle_state(ft, lambda lk: lk.stats.setpoints_accepted) == 0
    assert _vehicle_state(ft, lambda lk: lk.vehicle.autopilot.loiter_center_ne_m) == center
    lat, lon, _ = mav.ned_to_global(mav.DEFAULT_HOME, 250.0, 250.0, 0.0)
    c.send(ml.MAVLink_set_position_target_global_int_message(
        0, 1, 1, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, mav.deg_to_e7(lat), mav.deg_to_e7(lon), 100.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    _poll(lambda: _vehicle_state(ft, lambda lk: lk.stats.setpoints_accepted), lambda n: n == 1)
    assert _vehicle_state(ft, lambda lk: lk.stats.setpoints_rejected) == len(bad)


def test_d11_nan_velocity_echo_reports_ignored(fleet_factory: Any, client_factory: Any) -> None:
    """Position + NaN velocity: the vehicle flies to the position, and POSITION_TARGET_LOCAL_NED
    says so (velocity bits ignored, position bits used)."""
    ft, c = _setup(fleet_factory, client_factory)
    mask = int(T.AX_IGNORE | T.AY_IGNORE | T.AZ_IGNORE | T.YAW_IGNORE | T.YAW_RATE_IGNORE)
    vel_bits = int(T.VX_IGNORE | T.VY_IGNORE | T.VZ_IGNORE)
    pos_bits = int(T.X_IGNORE | T.Y_IGNORE | T.Z_IGNORE)
    for vel in ((NAN, 5.0, 0.0), (INF, INF, 0.0), (1.0, 2.0, NAN)):
        c.send(ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mask, 300.0, -150.0, -100.0, *vel, 0, 0, 0, 0, 0))
        n0 = _vehicle_state(ft, lambda lk: lk.stats.setpoints_accepted)
        _poll(lambda: _vehicle_state(ft, lambda lk: lk.stats.setpoints_accepted), _at_least(n0))
        tgt = c.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                                                        ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                                                        0, 0, 0, 0, 0, 0),
                        "POSITION_TARGET_LOCAL_NED")
        assert tgt.type_mask & vel_bits == vel_bits, (vel, hex(tgt.type_mask))
        assert tgt.type_mask & pos_bits == 0, (vel, hex(tgt.type_mask))
        assert all(math.isfinite(v) for v in (tgt.vx, tgt.vy, tgt.vz, tgt.x, tgt.y, tgt.z))
        assert (tgt.x, tgt.y) == (300.0, -150.0)
    assert _vehicle_state(ft, lambda lk: lk.vehicle.autopilot.loiter_center_ne_m) == (300.0, -150.0)


def test_parameter_cache_follows_every_set() -> None:
    """The autopilot caches the parameters its step reads: every accepted PARAM_SET reaches the next
    command (the cache is keyed on ParamStore.version), a refused one changes nothing."""
    from vehicle_sim.model.params import ParamError
    from vehicle_sim.model.vehicle import SimVehicle

    v = SimVehicle(1)
    ap = v.autopilot
    assert ap.cruise_speed_mps() == pytest.approx(10.0 * math.pi)
    v.set_param(mav.AIRSPEED_CRUISE, 20.0, 0.0)
    assert ap.cruise_speed_mps() == 20.0
    v.set_param(mav.AIRSPEED_MIN, 25.0, 0.0)
    assert ap.cruise_speed_mps() == 25.0  # clipped to the new minimum
    with pytest.raises(ParamError):
        v.set_param(mav.AIRSPEED_MIN, NAN, 0.0)
    assert ap.cruise_speed_mps() == 25.0
    v.set_param(mav.WP_LOITER_RAD, -300, 0.0)
    assert ap._p().loiter_radius_m == -300.0
