"""protocol.mavlink: codec (MAVLink 2, signing), modes, type masks, frame conversions."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import mavlink as pm
from protocol.mavlink import mavlink2


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(pm.PlaneMode.GUIDED), mavlink2.MAV_STATE_ACTIVE, 3,
    )
    return bytes(msg.pack(mav))


def test_codec_packs_mavlink2_frames() -> None:
    mav = pm.make_codec(7)
    buf = _heartbeat(mav)
    assert buf[0] == 0xFD == pm.MAVLINK2_STX
    assert buf[5] == 7 and buf[6] == pm.VEHICLE_COMPID  # sysid, compid in the v2 header
    assert mav.robust_parsing is True


def test_parse_buffer_round_trip() -> None:
    tx = pm.make_codec(3, 1)
    rx = pm.make_codec(pm.GCS_SYSID_DEFAULT, 190)
    sp = mavlink2.MAVLink_set_position_target_local_ned_message(
        1234, 3, 1, mavlink2.MAV_FRAME_LOCAL_NED, pm.TYPE_MASK_POS_VEL,
        100.5, -20.25, -100.0, 31.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )
    frames = bytes(sp.pack(tx)) + _heartbeat(tx)
    msgs = rx.parse_buffer(frames)
    assert msgs is not None and [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"]
    got = msgs[0]
    assert got.get_srcSystem() == 3 and got.type_mask == 0x09C0
    assert got.x == pytest.approx(100.5) and got.y == pytest.approx(-20.25) and got.vx == pytest.approx(31.0)
    assert msgs[1].custom_mode == pm.PlaneMode.GUIDED


def test_signing_codec_signs_and_verifies() -> None:
    key = bytes(range(32))
    tx = pm.make_codec(2, signing_key=key, link_id=5)
    buf = _heartbeat(tx)
    assert buf[0] == 0xFD and buf[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    payload_len = buf[1]
    assert len(buf) == 10 + payload_len + 2 + 13
    assert buf[10 + payload_len + 2] == 5  # link id is the first byte of the signature
    good = pm.make_codec(255, signing_key=key)
    msgs = good.parse_buffer(buf)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"
    assert good.signing.goodsig_count == 1
    wrong = pm.make_codec(255, signing_key=bytes(32 * [7]))
    bad = wrong.parse_buffer(buf) or []
    assert all(m.get_type() == "BAD_DATA" for m in bad)
    assert wrong.signing.badsig_count == 1


def test_signing_rejects_stale_timestamp() -> None:
    """A frame signed more than a minute behind the receiver's clock is a replay (signing spec)."""
    key = bytes(range(32))
    old = _heartbeat(pm.make_codec(2, signing_key=key, initial_timestamp=1000))
    rx = pm.make_codec(255, signing_key=key)
    assert all(m.get_type() == "BAD_DATA" for m in (rx.parse_buffer(old) or []))
    rx_same_epoch = pm.make_codec(255, signing_key=key, initial_timestamp=1000)
    msgs = rx_same_epoch.parse_buffer(old)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"


def test_signing_codec_rejects_unsigned_unless_allowed() -> None:
    key = b"k" * 32
    unsigned = _heartbeat(pm.make_codec(4))
    strict = pm.make_codec(255, signing_key=key)
    assert all(m.get_type() == "BAD_DATA" for m in (strict.parse_buffer(unsigned) or []))
    lax = pm.make_codec(255, signing_key=key, allow_unsigned_callback=lambda mav, msgid: msgid == 0)
    msgs = lax.parse_buffer(unsigned)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"


def test_signing_timestamp_from_wall_clock_by_default() -> None:
    mav = pm.make_codec(1, signing_key=bytes(32))
    # 2015-01-01 + 9 years, in 10 us units, is far above zero
    assert mav.signing.timestamp > pm.signing_timestamp(1420070400.0 + 9 * 365 * 86400)
    assert pm.signing_timestamp(1420070401.0) == 100_000


@pytest.mark.parametrize(
    "kwargs", [{"sysid": 0}, {"sysid": 256}, {"sysid": 1, "compid": 300}, {"sysid": 1, "signing_key": b"x"}]
)
def test_make_codec_validates(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        pm.make_codec(**kwargs)


def test_mode_numbers_match_pymavlink() -> None:
    from pymavlink import mavutil

    for number, name in mavutil.mode_mapping_apm.items():
        assert pm.mode_name(number) == name
        assert pm.mode_from_name(name) == number
    assert pm.mode_name(15) == "GUIDED" and pm.mode_name(99) == "MODE(99)"
    assert pm.mode_from_name(" guided ") is pm.PlaneMode.GUIDED
    assert pm.mode_from_name("FLY_BY_WIRE_A") is pm.PlaneMode.FBWA
    supported = (pm.PlaneMode.MANUAL, pm.PlaneMode.RTL, pm.PlaneMode.LOITER, pm.PlaneMode.GUIDED)
    assert set(supported) == pm.SUPPORTED_MODES
    assert supported == (0, 11, 12, 15)
    with pytest.raises(ValueError, match="unknown ArduPlane mode"):
        pm.mode_from_name("HOVER")


def test_type_masks() -> None:
    for bit in pm.PositionTargetTypemask:
        assert getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{bit.name}") == bit.value
    assert pm.TYPE_MASK_POS_VEL == 0x09C0
    assert pm.uses_position(0x09C0) and pm.uses_velocity(0x09C0) and not pm.uses_acceleration(0x09C0)
    m = pm.TYPE_MASK_POS_VEL_ACC
    assert pm.uses_position(m) and pm.uses_velocity(m) and pm.uses_acceleration(m)
    assert pm.uses_position(pm.TYPE_MASK_POS) and not pm.uses_velocity(pm.TYPE_MASK_POS)
    assert not pm.uses_position(pm.TYPE_MASK_VEL) and pm.uses_velocity(pm.TYPE_MASK_VEL)
    assert not pm.uses_acceleration(m | pm.PositionTargetTypemask.FORCE_SET)
    assert not pm.uses_position(pm.PositionTargetTypemask.Y_IGNORE)


def test_param_names_fit_mavlink() -> None:
    names = [getattr(pm, n) for n in pm.__all__ if n.isupper() and isinstance(getattr(pm, n), str)]
    assert pm.SIM_FLT_TYPE in names and pm.GUID_TIMEOUT in names
    assert all(len(n) <= 16 for n in names)


angles = st.floats(-10.0, 10.0, allow_nan=False)
coords = st.floats(-1e5, 1e5, allow_nan=False)


@given(coords, coords, angles)
def test_paper_ned_round_trip(x: float, z: float, psi: float) -> None:
    n, e, yaw = pm.paper_to_ned(x, z, psi)
    assert (n, e) == (x, z)
    assert -math.pi <= yaw < math.pi
    x2, z2, psi2 = pm.ned_to_paper(n, e, yaw)
    assert (x2, z2) == (x, z)
    assert math.isclose(math.cos(psi2), math.cos(psi), abs_tol=1e-9)
    assert math.isclose(math.sin(psi2), math.sin(psi), abs_tol=1e-9)


@given(st.floats(0.1, 100.0), angles)
def test_paper_velocity_is_eq2_in_ned(speed: float, psi: float) -> None:
    vn, ve = pm.paper_vel_to_ned(speed, psi)
    # eq. (2): x' = V cos psi_V, z' = -V sin psi_V, with x = north, z = east
    assert vn == pytest.approx(speed * math.cos(psi)) and ve == pytest.approx(-speed * math.sin(psi))
    # the NED heading of that velocity is -psi_V
    yaw = math.atan2(ve, vn)
    assert math.isclose(pm.wrap_pi(yaw - pm.yaw_from_psi_v(psi)), 0.0, abs_tol=1e-9)
    v2, psi2 = pm.ned_vel_to_paper(vn, ve)
    assert v2 == pytest.approx(speed) and pm.wrap_pi(psi2 - psi) == pytest.approx(0.0, abs=1e-9)


def test_frame_convention_examples() -> None:
    # heading east (yaw = +90 deg) is psi_V = -90 deg: z grows, x stays
    vn, ve = pm.paper_vel_to_ned(10.0, pm.psi_v_from_yaw(math.pi / 2))
    assert vn == pytest.approx(0.0, abs=1e-12) and ve == pytest.approx(10.0)


def _haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dl = math.radians(lon2 - lon1)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * pm.EARTH_RADIUS_M * math.asin(math.sqrt(a))


homes = st.builds(
    pm.Home, st.floats(-70.0, 70.0), st.floats(-179.0, 179.0), st.floats(-100.0, 3000.0)
)
offsets = st.floats(-7000.0, 7000.0, allow_nan=False)


@settings(max_examples=200)
@given(homes, offsets, offsets, st.floats(-500.0, 500.0))
def test_ned_global_round_trip_and_accuracy(home: pm.Home, n: float, e: float, d: float) -> None:
    lat, lon, alt = pm.ned_to_global(home, n, e, d)
    assert alt == pytest.approx(home.alt_m - d)
    n2, e2, d2 = pm.global_to_ned(home, lat, lon, alt)
    assert abs(n2 - n) < 1e-6 and abs(e2 - e) < 1e-6 and abs(d2 - d) < 1e-6
    # flat earth vs the great-circle distance on the WGS84-radius sphere: < 0.1 m within 10 km
    assert abs(_haversine_m(home.lat_deg, home.lon_deg, lat, lon) - math.hypot(n, e)) < 0.1


def test_ned_global_default_home_and_e7() -> None:
    home = pm.DEFAULT_HOME
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (-35.363261, 149.165230, 584.0)
    lat, lon, alt = pm.ned_to_global(home, 1000.0, 0.0, -100.0)
    assert alt == 684.0 and lon == pytest.approx(home.lon_deg)
    assert (lat - home.lat_deg) * math.pi / 180.0 * pm.EARTH_RADIUS_M == pytest.approx(1000.0)
    # 1e-7 deg is 1.1 cm: int32 quantization keeps the position to 1 cm
    lat_i, lon_i = pm.deg_to_e7(lat), pm.deg_to_e7(lon)
    assert isinstance(lat_i, int) and -(2**31) <= lat_i < 2**31
    n, e, _ = pm.global_to_ned(home, pm.e7_to_deg(lat_i), pm.e7_to_deg(lon_i))
    assert abs(n - 1000.0) < 0.011 and abs(e) < 0.011
    assert pm.global_to_ned(home, home.lat_deg, home.lon_deg) == (0.0, 0.0, 0.0)


def test_home_validates() -> None:
    with pytest.raises(ValueError):
        pm.Home(95.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        pm.Home(0.0, 0.0, math.nan)
