"""Interop: the real MAVSDK (C++ library, via the ``mavsdk`` 4.x ctypes binding) against a 2-vehicle fleet.

The fleet runs as a subprocess on ephemeral loopback ports and streams to one ``--out`` port, where a
MAVSDK instance listens (``udpin://127.0.0.1:PORT``); a second MAVSDK instance talks to vehicle 2 alone
(``udpout://127.0.0.1:<vehicle 2 port>``). A pymavlink client on its own socket watches vehicle 1's
HEARTBEAT custom_mode as ground truth for MAVSDK's flight-mode mapping and its mode-changing actions.

``Telemetry.in_air()`` / ``landed_state()`` come from EXTENDED_SYS_STATE.landed_state (streamed at
1 Hz: IN_AIR) and ``Telemetry.gps_info()`` from GPS_RAW_INT (2 Hz: 3D fix, 10 satellites); MAVSDK's
``set_rate_landed_state`` / ``set_rate_gps_info`` (MAV_CMD_SET_MESSAGE_INTERVAL) are accepted.

Known gap, tolerated rather than asserted (see the comment at the check):

* MAVSDK's Telemetry.FlightMode has no GUIDED: 4.x maps ArduPlane GUIDED (15) to ``UNKNOWN`` (older
  versions: ``OFFBOARD``). LOITER and RTL map to ``HOLD`` and ``RETURN_TO_LAUNCH``.

Bounded in time; every MAVSDK instance, socket and process is released in ``finally``/teardown.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from typing import Any, TypeVar

import pytest

from protocol import mavlink as mav
from protocol.mavlink import mavlink2 as ml
from tests.conftest import LOOPBACK, FleetProcess, MavClient, require_tool
from vehicle_sim.model.params import PARAM_SPECS

pytestmark = [pytest.mark.interop, pytest.mark.timeout(60)]

try:  # the binding loads libcmavsdk.so (shipped in the wheel) at import
    import mavsdk  # noqa: F401

    MAVSDK_MISSING = ""
except (ImportError, OSError) as exc:  # not installed, or libcmavsdk.so failing to load (OSError)
    MAVSDK_MISSING = f"mavsdk (MAVSDK's native binding) not importable ({exc!r}): pip install mavsdk==4.1.0"

# ArduPlane custom modes (HEARTBEAT.custom_mode)
PLANE_RTL, PLANE_LOITER, PLANE_GUIDED = 11, 12, 15

T = TypeVar("T")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _wait(what: str, fn: Callable[[], T], ok: Callable[[T], bool], timeout: float = 5.0) -> T:
    """Poll ``fn()`` until ``ok(value)``; AssertionError with the last value on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        value = fn()
        if ok(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: still {value!r} after {timeout} s")
        time.sleep(0.05)


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Equirectangular distance, plenty for a few km."""
    k = math.pi / 180.0 * 6_371_000.0
    return math.hypot((lat2 - lat1) * k, (lon2 - lon1) * k * math.cos(math.radians(lat1)))


def test_mavsdk_discovers_reads_telemetry_params_and_acts(
        fleet_process_factory: Any, client_factory: Any) -> None:
    require_tool(MAVSDK_MISSING)
    from mavsdk import (
        Autopilot,
        ComponentType,
        Configuration,
        LogLevel,
        Mavsdk,
        Vehicle,
        log_subscribe,
        log_unsubscribe,
    )
    from mavsdk.plugins.action import Action, ActionError, ActionResult
    from mavsdk.plugins.info import Info
    from mavsdk.plugins.param import Param, ParamError, ParamResult
    from mavsdk.plugins.telemetry import FixType, FlightMode, LandedState, Telemetry, TelemetryError

    log: list[str] = []

    def on_log(level: Any, message: str, file: str | None, line: int) -> bool:
        if level >= LogLevel.WARN:
            log.append(f"[{level.name}] {message}")
        return True  # keep MAVSDK's own console output quiet

    log_subscribe(on_log)
    instances: list[Any] = []
    try:
        def new_mavsdk() -> Any:
            m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            instances.append(m)
            return m

        # --- MAVSDK listens first, so the fleet's first datagrams already land on a bound socket
        gcs = new_mavsdk()
        assert gcs.version().startswith("v4."), gcs.version()
        out_port = _free_udp_port()
        gcs.add_any_connection_with_handle(f"udpin://{LOOPBACK}:{out_port}")
        fp: FleetProcess = fleet_process_factory(
            "--count", "2", "--base-port", "0", "--out", f"{LOOPBACK}:{out_port}", "--duration", "55")
        assert sorted(fp.ports) == [1, 2], fp.lines

        # --- discovery: both systems, connected, ArduPilot fixed-wing autopilots
        first = gcs.first_autopilot(10.0)
        assert first is not None, f"MAVSDK found no autopilot; log: {log[-20:]}"
        systems = _wait("systems discovered", gcs.get_systems,
                        lambda ss: sorted(s.get_system_id() for s in ss) == [1, 2])
        by_id = {s.get_system_id(): s for s in systems}
        for sysid, s in by_id.items():
            # a system can be created by its first telemetry frame; "connected" needs a HEARTBEAT
            _wait(f"system {sysid} connected", s.is_connected, bool)
            assert s.has_autopilot(), sysid
            assert s.autopilot_type() == Autopilot.ARDUPILOT, (sysid, s.autopilot_type())
            assert s.vehicle_type() == Vehicle.FIXED_WING, (sysid, s.vehicle_type())
            assert 1 in s.component_ids(), (sysid, s.component_ids())
        s1 = by_id[1]

        # --- AUTOPILOT_VERSION as MAVSDK's Info plugin decodes it (ArduPlane 4.5.0)
        info = Info(s1)
        version = _wait("Info.get_version", info.get_version, lambda v: v.flight_sw_major != 0)
        assert (version.flight_sw_major, version.flight_sw_minor, version.flight_sw_patch) == (4, 5, 0)
        ident = info.get_identification()
        assert ident.hardware_uid.strip("0") != "", ident

        # --- telemetry
        watch: MavClient = client_factory(fp.ports[1])  # pymavlink ground truth for vehicle 1
        watch.heartbeat()
        tel = Telemetry(s1)
        home = mav.DEFAULT_HOME
        pos = _wait("Telemetry.position", tel.position, lambda p: math.isfinite(p.latitude_deg))
        assert _distance_m(pos.latitude_deg, pos.longitude_deg, home.lat_deg, home.lon_deg) < 2000.0, pos
        assert 20.0 < pos.relative_altitude_m < 1000.0, pos
        assert pos.absolute_altitude_m - pos.relative_altitude_m == pytest.approx(home.alt_m, abs=0.5)
        t_pos = time.monotonic()
        pos2 = _wait("Telemetry.position moving", tel.position,  # flying at ~31 m/s
                     lambda p: _distance_m(pos.latitude_deg, pos.longitude_deg, p.latitude_deg,
                                           p.longitude_deg) > 3.0, timeout=3.0)
        moved = _distance_m(pos.latitude_deg, pos.longitude_deg, pos2.latitude_deg, pos2.longitude_deg)
        assert moved < 31.4 * (time.monotonic() - t_pos) + 40.0, (pos, pos2)  # no jump either
        hp = _wait("Telemetry.home", tel.home, lambda h: math.isfinite(h.latitude_deg))
        assert hp.latitude_deg == pytest.approx(home.lat_deg, abs=1e-6), hp
        assert hp.longitude_deg == pytest.approx(home.lon_deg, abs=1e-6), hp
        assert hp.absolute_altitude_m == pytest.approx(home.alt_m, abs=0.01), hp
        fw = _wait("Telemetry.fixedwing_metrics", tel.fixedwing_metrics,
                   lambda f: math.isfinite(f.airspeed_m_s) and f.airspeed_m_s > 0)
        assert 20.0 < fw.airspeed_m_s < 45.0, fw
        att = _wait("Telemetry.attitude_euler", tel.attitude_euler, lambda a: math.isfinite(a.yaw_deg))
        assert -90.0 < att.roll_deg < 90.0 and -45.0 < att.pitch_deg < 45.0, att
        assert _wait("Telemetry.armed", tel.armed, bool) is True  # the fleet starts airborne and armed
        health = _wait("Telemetry.health", tel.health, lambda h: h.is_global_position_ok)
        assert health.is_local_position_ok and health.is_home_position_ok, health

        # GUIDED: ground truth from the vehicle's HEARTBEAT, MAVSDK's mapping of it
        _, hb = watch.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, 3.0)
        assert hb.custom_mode == PLANE_GUIDED, hb
        assert (hb.type, hb.autopilot) == (ml.MAV_TYPE_FIXED_WING, ml.MAV_AUTOPILOT_ARDUPILOTMEGA), hb
        guided_fm = tel.flight_mode()
        # MAVSDK 4.x: plane GUIDED -> internal FlightMode::Guided, which Telemetry.FlightMode lacks ->
        # UNKNOWN (MAVSDK <= 2 mapped it to OFFBOARD). Any other value would be a wrong decoding.
        assert guided_fm in (FlightMode.UNKNOWN, FlightMode.OFFBOARD), guided_fm

        # in_air/landed_state: from EXTENDED_SYS_STATE (1 Hz); the airborne plane is IN_AIR
        landed = _wait("Telemetry.landed_state", tel.landed_state, lambda x: x == LandedState.IN_AIR, 3.0)
        assert tel.in_air() is True
        # gps_info: from GPS_RAW_INT (2 Hz), a 3D fix with satellites
        gps = _wait("Telemetry.gps_info", tel.gps_info, lambda g: g.num_satellites > 0, 3.0)
        assert gps.fix_type == FixType.FIX_3D and gps.num_satellites == 10, gps
        # MAVSDK sets both rates with MAV_CMD_SET_MESSAGE_INTERVAL: accepted (TelemetryError otherwise)
        try:
            tel.set_rate_landed_state(2.0)
            tel.set_rate_gps_info(5.0)
        except TelemetryError as exc:
            raise AssertionError(f"set_rate refused: {exc.result!r}") from exc
        t0 = time.monotonic()
        watch.set_interval(1, ml.MAVLINK_MSG_ID_GPS_RAW_INT, 5.0)  # on the watcher's own channel too
        watch.wait_for("GPS_RAW_INT", timeout=2.0, since=t0)
        assert tel.gps_info().fix_type == FixType.FIX_3D and tel.in_air() is True

        # --- parameters, vehicle 1 (udpin instance)
        p1 = Param(s1)
        assert p1.get_param_int(mav.FS_GCS_ENABL) == 0
        assert p1.get_param_float(mav.GUID_TIMEOUT) == pytest.approx(3.0)
        with pytest.raises(ParamError) as wrong:
            p1.get_param_float(mav.FS_GCS_ENABL)  # the vehicle reports it INT32: MAVSDK keeps the type
        assert wrong.value.result == ParamResult.WRONG_TYPE
        assert p1.set_param_float(mav.GUID_TIMEOUT, 2.5) == ParamResult.SUCCESS
        assert p1.get_param_float(mav.GUID_TIMEOUT) == pytest.approx(2.5)
        with pytest.raises(ParamError):
            p1.set_param_float(mav.GUID_TIMEOUT, 10.0)  # outside [0.1, 5]: the vehicle keeps 2.5
        assert p1.get_param_float(mav.GUID_TIMEOUT) == pytest.approx(2.5)
        allp = p1.get_all_params()
        names = {x.name for x in allp.int_params} | {x.name for x in allp.float_params}
        assert names == {s.name for s in PARAM_SPECS}, names ^ {s.name for s in PARAM_SPECS}
        assert {x.name for x in allp.int_params} == {s.name for s in PARAM_SPECS if s.is_int}
        assert {x.name: x.value for x in allp.float_params}[mav.GUID_TIMEOUT] == pytest.approx(2.5)

        # --- vehicle 2 alone, through a second MAVSDK instance on udpout
        solo = new_mavsdk()
        solo.add_any_connection_with_handle(f"udpout://{LOOPBACK}:{fp.ports[2]}")
        s2 = solo.first_autopilot(10.0)
        assert s2 is not None and s2.get_system_id() == 2
        time.sleep(1.2)  # vehicle 1 streams only to the --out port: it must not show up here
        assert [s.get_system_id() for s in solo.get_systems()] == [2]
        tel2 = Telemetry(s2)
        pos_b = _wait("vehicle 2 position", tel2.position, lambda p: math.isfinite(p.latitude_deg))
        assert _distance_m(pos_b.latitude_deg, pos_b.longitude_deg, home.lat_deg, home.lon_deg) < 2000.0
        p2 = Param(s2)
        assert p2.set_param_int(mav.WP_LOITER_RAD, -150) == ParamResult.SUCCESS  # negative INT32
        assert p2.get_param_int(mav.WP_LOITER_RAD) == -150
        assert p1.get_param_int(mav.WP_LOITER_RAD) == 200  # vehicle 1's store is its own
        assert p2.get_param_float(mav.GUID_TIMEOUT) == pytest.approx(3.0)

        # --- actions on vehicle 1; the HEARTBEAT custom_mode is the ground truth
        act = Action(s1)
        with pytest.raises(ActionError) as refused:
            act.disarm()  # in flight above stall speed: refused, as ArduPlane does
        assert refused.value.result in (ActionResult.COMMAND_DENIED, ActionResult.FAILED)
        assert tel.armed() is True

        def mode_seen(custom_mode: int, mavsdk_mode: Any) -> None:
            t0 = time.monotonic()
            watch.heartbeat()
            watch.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
                           and m.custom_mode == custom_mode, timeout=3.0, since=t0)
            _wait(f"MAVSDK flight mode for custom_mode {custom_mode}", tel.flight_mode,
                  lambda fm: fm == mavsdk_mode, timeout=3.0)

        assert act.hold() == ActionResult.SUCCESS
        mode_seen(PLANE_LOITER, FlightMode.HOLD)
        assert act.return_to_launch() == ActionResult.SUCCESS
        mode_seen(PLANE_RTL, FlightMode.RETURN_TO_LAUNCH)
        assert tel2.flight_mode() == guided_fm  # vehicle 2 untouched by vehicle 1's commands

        print(f"MAVSDK {gcs.version()}: systems {sorted(by_id)}, {s1.autopilot_type().name} "
              f"{s1.vehicle_type().name}, fw {version.flight_sw_major}.{version.flight_sw_minor}."
              f"{version.flight_sw_patch}; pos ({pos.latitude_deg:.6f}, {pos.longitude_deg:.6f}) "
              f"rel {pos.relative_altitude_m:.1f} m; airspeed {fw.airspeed_m_s:.2f} m/s; "
              f"GUIDED -> {guided_fm.name}; landed_state {landed.name}; gps {gps.fix_type.name} "
              f"{gps.num_satellites} sats; "
              f"{len(names)} params; MAVSDK warnings: {len(log)}")
    finally:
        for m in instances:
            m.destroy()
        log_unsubscribe()
