"""Issue 9: HOME_POSITION as ArduPilot serves it, over loopback with pymavlink's mavutil (as MAVProxy).

MAV_CMD_GET_HOME_POSITION (MAVProxy sends it every few seconds until it has a home) -> ACCEPTED,
HOME_POSITION and GPS_GLOBAL_ORIGIN; REQUEST_MESSAGE(242) -> HOME_POSITION; DO_SET_HOME moves home
(the RTL target) and HOME_POSITION goes to every channel.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.mavlink import mavlink2 as ml
from tests.conftest import LOOPBACK, FleetThread, MavClient, ack_for

pytestmark = pytest.mark.timeout(60)

HOME = mav.DEFAULT_HOME


@pytest.fixture
def mavutil_conn(fleet_factory: Callable[..., FleetThread]) -> Iterator[tuple[FleetThread, Any]]:
    """A fleet of one and a mavutil ``udpout`` connection to it that has seen its heartbeat."""
    from pymavlink import mavutil

    ft = fleet_factory()
    conn = mavutil.mavlink_connection(f"udpout:{LOOPBACK}:{ft.ports[0]}", source_system=255,
                                      source_component=190)
    try:
        deadline = time.monotonic() + 10
        hb = None
        while hb is None:
            assert time.monotonic() < deadline, "mavutil saw no heartbeat"
            conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        assert conn.mavlink20()
        yield ft, conn
    finally:
        conn.close()


def _recv(conn: Any, pred: Callable[[Any], bool], timeout: float = 3.0) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        assert remaining > 0, "no matching message"
        m = conn.recv_match(blocking=True, timeout=min(remaining, 0.5))
        if m is not None and pred(m):
            return m


def _is_ack(command: int) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


def _assert_home(hp: Any, lat_deg: float, lon_deg: float, alt_m: float, ned: tuple[float, float, float],
                 tol_m: float = 0.05) -> None:
    """``tol_m``: a COMMAND_LONG carries lat/lon as float32 (about 0.5 m at this latitude)."""
    tol_e7 = tol_m / 0.0111  # 1 degE7 = 1.11 cm of latitude
    assert hp.latitude == pytest.approx(mav.deg_to_e7(lat_deg), abs=tol_e7)
    assert hp.longitude == pytest.approx(mav.deg_to_e7(lon_deg), abs=tol_e7)
    assert hp.altitude == pytest.approx(alt_m * 1000, abs=1)
    assert (hp.x, hp.y, hp.z) == tuple(pytest.approx(v, abs=tol_m) for v in ned)
    assert list(hp.q) == [1.0, 0.0, 0.0, 0.0]  # ArduPlane 4.5: identity
    assert (hp.approach_x, hp.approach_y, hp.approach_z) == (0.0, 0.0, 0.0)


def test_get_home_position_mavproxy_style(mavutil_conn: tuple[FleetThread, Any]) -> None:
    """MAVProxy's frame (target component 0, all params 0): ACCEPTED, not UNSUPPORTED, then
    HOME_POSITION (the fleet's home, at the local origin) and GPS_GLOBAL_ORIGIN."""
    _, conn = mavutil_conn
    conn.mav.command_long_send(1, 0, ml.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = _recv(conn, _is_ack(ml.MAV_CMD_GET_HOME_POSITION))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    hp = _recv(conn, lambda m: m.get_type() == "HOME_POSITION")
    _assert_home(hp, HOME.lat_deg, HOME.lon_deg, HOME.alt_m, (0.0, 0.0, 0.0))
    origin = _recv(conn, lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN")
    assert (origin.latitude, origin.longitude) == (mav.deg_to_e7(HOME.lat_deg), mav.deg_to_e7(HOME.lon_deg))
    assert origin.altitude == round(HOME.alt_m * 1000)


def test_request_message_home_position(mavutil_conn: tuple[FleetThread, Any]) -> None:
    _, conn = mavutil_conn
    conn.mav.command_long_send(1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, ml.MAVLINK_MSG_ID_HOME_POSITION,
                               0, 0, 0, 0, 0, 0)
    assert _recv(conn, _is_ack(ml.MAV_CMD_REQUEST_MESSAGE)).result == ml.MAV_RESULT_ACCEPTED
    _assert_home(_recv(conn, lambda m: m.get_type() == "HOME_POSITION"), HOME.lat_deg, HOME.lon_deg,
                 HOME.alt_m, (0.0, 0.0, 0.0))


def test_do_set_home_moves_rtl_target_and_broadcasts(fleet_factory: Any, client_factory: Any) -> None:
    """DO_SET_HOME to a location: ACCEPTED, HOME_POSITION to every GCS (not only the sender), RTL
    flies there; param1 = 1: here; out of range: DENIED; 100 km away: FAILED, home unchanged."""
    ft = fleet_factory()
    a: MavClient = client_factory(ft.ports[0])
    b: MavClient = client_factory(ft.ports[0])
    for c in (a, b):
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=5)
    lat, lon, _ = mav.ned_to_global(HOME, 500.0, -300.0, 0.0)
    t0 = time.monotonic()
    ack = a.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, lat, lon,
                                                    HOME.alt_m + 20.0),
                    ack_for(ml.MAV_CMD_DO_SET_HOME))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    for c in (a, b):
        _, hp = c.wait_for("HOME_POSITION", timeout=3, since=t0)
        _assert_home(hp, lat, lon, HOME.alt_m + 20.0, (500.0, -300.0, -20.0), tol_m=1.0)
    a.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0),
              ack_for(ml.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    center = ft.call(lambda: ft.fleet.links[0].vehicle.autopilot.loiter_center_ne_m)
    assert center == (pytest.approx(500.0, abs=1.0), pytest.approx(-300.0, abs=1.0))
    # param1 = 1: the current position
    t1 = time.monotonic()
    ack = a.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_DO_SET_HOME, 0, 1, 0, 0, 0, 0, 0, 0),
                    ack_for(ml.MAV_CMD_DO_SET_HOME))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    _, hp = b.wait_for("HOME_POSITION", timeout=3, since=t1)
    n, e, _ = ft.call(lambda: ft.fleet.links[0].vehicle.home_ned_m)
    assert (hp.x, hp.y) == (pytest.approx(n, abs=0.05), pytest.approx(e, abs=0.05))
    assert hp.z == pytest.approx(-100.0, abs=0.05)  # the vehicle flies 100 m above the origin
    before = ft.call(lambda: ft.fleet.links[0].vehicle.home_ned_m)
    for params, result in (((0, 0, 0, 0, 95.0, 8.0, 500.0), ml.MAV_RESULT_DENIED),
                           ((0, 0, 0, 0, 47.4, 200.0, 500.0), ml.MAV_RESULT_DENIED),
                           ((2, 0, 0, 0, 0, 0, 0), ml.MAV_RESULT_DENIED),
                           ((0, 0, 0, 0, HOME.lat_deg + 1.0, HOME.lon_deg, 500.0), ml.MAV_RESULT_FAILED)):
        ack = a.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_DO_SET_HOME, 0, *params),
                        ack_for(ml.MAV_CMD_DO_SET_HOME))
        assert ack.result == result, params
    assert ft.call(lambda: ft.fleet.links[0].vehicle.home_ned_m) == before
