"""protocol.mavlink and protocol.ardupilot: codec (MAVLink 2, signing), ids, modes, base mode, stream
groups, type masks, frame conversions."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import ardupilot
from protocol import mavlink as mav
from protocol.mavlink import mavlink2


def _heartbeat(codec: mavlink2.MAVLink) -> bytes:
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mav.PlaneMode.GUIDED), mavlink2.MAV_STATE_ACTIVE, 3,
    )
    return bytes(msg.pack(codec))


def test_codec_packs_mavlink2_frames() -> None:
    codec = mav.make_codec(7)
    buf = _heartbeat(codec)
    assert buf[0] == 0xFD == mav.MAVLINK2_STX
    assert buf[5] == 7 and buf[6] == mav.VEHICLE_COMPID  # sysid, compid in the v2 header
    assert codec.robust_parsing is True


def test_parse_buffer_round_trip() -> None:
    tx = mav.make_codec(3, 1)
    rx = mav.make_codec(mav.GCS_SYSID_DEFAULT, 190)
    sp = mavlink2.MAVLink_set_position_target_local_ned_message(
        1234, 3, 1, mavlink2.MAV_FRAME_LOCAL_NED, mav.TYPE_MASK_POS_VEL,
        100.5, -20.25, -100.0, 31.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )
    frames = bytes(sp.pack(tx)) + _heartbeat(tx)
    msgs = rx.parse_buffer(frames)
    assert msgs is not None and [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"]
    got = msgs[0]
    assert got.get_srcSystem() == 3 and got.type_mask == 0x09C0
    assert got.x == pytest.approx(100.5) and got.y == pytest.approx(-20.25) and got.vx == pytest.approx(31.0)
    assert msgs[1].custom_mode == mav.PlaneMode.GUIDED


def test_signing_codec_signs_and_verifies() -> None:
    key = bytes(range(32))
    tx = mav.make_codec(2, signing_key=key, link_id=5)
    buf = _heartbeat(tx)
    assert buf[0] == 0xFD and buf[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    payload_len = buf[1]
    assert len(buf) == 10 + payload_len + 2 + 13
    assert buf[10 + payload_len + 2] == 5  # link id is the first byte of the signature
    good = mav.make_codec(255, signing_key=key)
    msgs = good.parse_buffer(buf)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"
    assert good.signing.goodsig_count == 1
    wrong = mav.make_codec(255, signing_key=bytes(32 * [7]))
    bad = wrong.parse_buffer(buf) or []
    assert all(m.get_type() == "BAD_DATA" for m in bad)
    assert wrong.signing.badsig_count == 1


def test_signing_rejects_stale_timestamp() -> None:
    """A frame signed more than a minute behind the receiver's clock is a replay (signing spec)."""
    key = bytes(range(32))
    old = _heartbeat(mav.make_codec(2, signing_key=key, initial_timestamp=1000))
    rx = mav.make_codec(255, signing_key=key)
    assert all(m.get_type() == "BAD_DATA" for m in (rx.parse_buffer(old) or []))
    rx_same_epoch = mav.make_codec(255, signing_key=key, initial_timestamp=1000)
    msgs = rx_same_epoch.parse_buffer(old)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"


def test_signing_codec_rejects_unsigned_unless_allowed() -> None:
    key = b"k" * 32
    unsigned = _heartbeat(mav.make_codec(4))
    strict = mav.make_codec(255, signing_key=key)
    assert all(m.get_type() == "BAD_DATA" for m in (strict.parse_buffer(unsigned) or []))
    lax = mav.make_codec(255, signing_key=key, allow_unsigned_callback=lambda codec, msgid: msgid == 0)
    msgs = lax.parse_buffer(unsigned)
    assert msgs and msgs[0].get_type() == "HEARTBEAT"


def test_signing_timestamp_from_wall_clock_by_default() -> None:
    codec = mav.make_codec(1, signing_key=bytes(32))
    # 2015-01-01 + 9 years, in 10 us units, is far above zero
    assert codec.signing.timestamp > mav.signing_timestamp(1420070400.0 + 9 * 365 * 86400)
    assert mav.signing_timestamp(1420070401.0) == 100_000


@pytest.mark.parametrize(
    "kwargs", [{"sysid": 0}, {"sysid": 256}, {"sysid": 1, "compid": 300}, {"sysid": 1, "signing_key": b"x"}]
)
def test_make_codec_validates(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        mav.make_codec(**kwargs)


def test_mode_numbers_match_pymavlink() -> None:
    from pymavlink import mavutil

    for number, name in mavutil.mode_mapping_apm.items():
        assert mav.mode_name(number) == name
        assert mav.mode_from_name(name) == number
    assert mav.mode_name(15) == "GUIDED" and mav.mode_name(99) == "MODE(99)"
    assert mav.mode_from_name(" guided ") is mav.PlaneMode.GUIDED
    assert mav.mode_from_name("FLY_BY_WIRE_A") is mav.PlaneMode.FBWA
    supported = (mav.PlaneMode.MANUAL, mav.PlaneMode.RTL, mav.PlaneMode.LOITER, mav.PlaneMode.GUIDED)
    assert set(supported) == mav.SUPPORTED_MODES
    assert supported == (0, 11, 12, 15)
    with pytest.raises(ValueError, match="unknown ArduPlane mode"):
        mav.mode_from_name("HOVER")


def test_type_masks() -> None:
    for bit in mav.PositionTargetTypemask:
        assert getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{bit.name}") == bit.value
    assert mav.TYPE_MASK_POS_VEL == 0x09C0
    assert mav.uses_position(0x09C0) and mav.uses_velocity(0x09C0) and not mav.uses_acceleration(0x09C0)
    m = mav.TYPE_MASK_POS_VEL_ACC
    assert mav.uses_position(m) and mav.uses_velocity(m) and mav.uses_acceleration(m)
    assert mav.uses_position(mav.TYPE_MASK_POS) and not mav.uses_velocity(mav.TYPE_MASK_POS)
    assert not mav.uses_position(mav.TYPE_MASK_VEL) and mav.uses_velocity(mav.TYPE_MASK_VEL)
    assert not mav.uses_acceleration(m | mav.PositionTargetTypemask.FORCE_SET)
    assert not mav.uses_position(mav.PositionTargetTypemask.Y_IGNORE)


def test_param_names_fit_mavlink() -> None:
    names = [getattr(mav, n) for n in mav.__all__ if n.isupper() and isinstance(getattr(mav, n), str)]
    assert mav.SIM_FLT_TYPE in names and mav.GUID_TIMEOUT in names
    assert all(len(n) <= 16 for n in names)


angles = st.floats(-10.0, 10.0, allow_nan=False)
coords = st.floats(-1e5, 1e5, allow_nan=False)


@given(coords, coords, angles)
def test_paper_ned_round_trip(x: float, z: float, psi: float) -> None:
    n, e, yaw = mav.paper_to_ned(x, z, psi)
    assert (n, e) == (x, z)
    assert -math.pi <= yaw < math.pi
    x2, z2, psi2 = mav.ned_to_paper(n, e, yaw)
    assert (x2, z2) == (x, z)
    assert math.isclose(math.cos(psi2), math.cos(psi), abs_tol=1e-9)
    assert math.isclose(math.sin(psi2), math.sin(psi), abs_tol=1e-9)


@given(st.floats(0.1, 100.0), angles)
def test_paper_velocity_is_eq2_in_ned(speed: float, psi: float) -> None:
    vn, ve = mav.paper_vel_to_ned(speed, psi)
    # eq. (2): x' = V cos psi_V, z' = -V sin psi_V, with x = north, z = east
    assert vn == pytest.approx(speed * math.cos(psi)) and ve == pytest.approx(-speed * math.sin(psi))
    # the NED heading of that velocity is -psi_V
    yaw = math.atan2(ve, vn)
    assert math.isclose(mav.wrap_pi(yaw - mav.yaw_from_psi_v(psi)), 0.0, abs_tol=1e-9)
    v2, psi2 = mav.ned_vel_to_paper(vn, ve)
    assert v2 == pytest.approx(speed) and mav.wrap_pi(psi2 - psi) == pytest.approx(0.0, abs=1e-9)


def test_frame_convention_examples() -> None:
    # heading east (yaw = +90 deg) is psi_V = -90 deg: z grows, x stays
    vn, ve = mav.paper_vel_to_ned(10.0, mav.psi_v_from_yaw(math.pi / 2))
    assert vn == pytest.approx(0.0, abs=1e-12) and ve == pytest.approx(10.0)


def _haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dl = math.radians(lon2 - lon1)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * mav.EARTH_RADIUS_M * math.asin(math.sqrt(a))


homes = st.builds(
    mav.Home, st.floats(-70.0, 70.0), st.floats(-179.0, 179.0), st.floats(-100.0, 3000.0)
)
offsets = st.floats(-7000.0, 7000.0, allow_nan=False)


@settings(max_examples=200)
@given(homes, offsets, offsets, st.floats(-500.0, 500.0))
def test_ned_global_round_trip_and_accuracy(home: mav.Home, n: float, e: float, d: float) -> None:
    lat, lon, alt = mav.ned_to_global(home, n, e, d)
    assert alt == pytest.approx(home.alt_m - d)
    n2, e2, d2 = mav.global_to_ned(home, lat, lon, alt)
    assert abs(n2 - n) < 1e-6 and abs(e2 - e) < 1e-6 and abs(d2 - d) < 1e-6
    # flat earth vs the great-circle distance on the WGS84-radius sphere: < 0.1 m within 10 km
    assert abs(_haversine_m(home.lat_deg, home.lon_deg, lat, lon) - math.hypot(n, e)) < 0.1


def test_ned_global_default_home_and_e7() -> None:
    home = mav.DEFAULT_HOME
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (-35.363261, 149.165230, 584.0)
    lat, lon, alt = mav.ned_to_global(home, 1000.0, 0.0, -100.0)
    assert alt == 684.0 and lon == pytest.approx(home.lon_deg)
    assert (lat - home.lat_deg) * math.pi / 180.0 * mav.EARTH_RADIUS_M == pytest.approx(1000.0)
    # 1e-7 deg is 1.1 cm: int32 quantization keeps the position to 1 cm
    lat_i, lon_i = mav.deg_to_e7(lat), mav.deg_to_e7(lon)
    assert isinstance(lat_i, int) and -(2**31) <= lat_i < 2**31
    n, e, _ = mav.global_to_ned(home, mav.e7_to_deg(lat_i), mav.e7_to_deg(lon_i))
    assert abs(n - 1000.0) < 0.011 and abs(e) < 0.011
    assert mav.global_to_ned(home, home.lat_deg, home.lon_deg) == (0.0, 0.0, 0.0)


def test_home_validates() -> None:
    with pytest.raises(ValueError):
        mav.Home(95.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        mav.Home(0.0, 0.0, math.nan)


def test_ardupilot_ids_match_pymavlink() -> None:
    """protocol.ardupilot defines the MAVLink numbers it needs without pymavlink: each one checked."""
    names = [n for n in ardupilot.__all__ if n.startswith(("MSG_ID_", "MAV_DATA_STREAM_", "MAV_MODE_FLAG_"))]
    assert len(names) >= 30
    for name in names:
        dialect = "MAVLINK_" + name if name.startswith("MSG_ID_") else name
        assert getattr(ardupilot, name) == getattr(mavlink2, dialect), name
    flags = [getattr(mavlink2, n) for n in dir(mavlink2)
             if n.startswith("MAV_MODE_FLAG_") and "DECODE" not in n and not n.endswith("ENUM_END")]
    assert sorted(flags) == sorted(getattr(ardupilot, n) for n in names if n.startswith("MAV_MODE_FLAG_"))


def test_base_mode_as_arduplane() -> None:
    f = mavlink2
    custom, stabilize = f.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, f.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert ardupilot.base_mode_for(int(mav.PlaneMode.GUIDED), True) == (
        custom | stabilize | f.MAV_MODE_FLAG_GUIDED_ENABLED | f.MAV_MODE_FLAG_SAFETY_ARMED)
    assert ardupilot.base_mode_for(int(mav.PlaneMode.MANUAL), False) == (
        custom | f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    assert ardupilot.base_mode_for(int(mav.PlaneMode.FBWA), False) == custom | stabilize
    assert ardupilot.base_mode_for(99, True) == (  # an unknown mode: stabilize, not guided
        custom | stabilize | f.MAV_MODE_FLAG_SAFETY_ARMED)
    for m in mav.PlaneMode:
        bm = ardupilot.base_mode_for(int(m), False)
        assert bool(bm & f.MAV_MODE_FLAG_GUIDED_ENABLED) == (m in ardupilot.GUIDED_LIKE_MODES)
        assert bool(bm & f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED) == (m in ardupilot.MANUAL_LIKE_MODES)


def test_data_stream_groups() -> None:
    g = ardupilot.DATA_STREAM_GROUPS
    assert set(g) == {mavlink2.MAV_DATA_STREAM_ALL, mavlink2.MAV_DATA_STREAM_RAW_SENSORS,
                      mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS, mavlink2.MAV_DATA_STREAM_RC_CHANNELS,
                      mavlink2.MAV_DATA_STREAM_RAW_CONTROLLER, mavlink2.MAV_DATA_STREAM_POSITION,
                      mavlink2.MAV_DATA_STREAM_EXTRA1, mavlink2.MAV_DATA_STREAM_EXTRA2,
                      mavlink2.MAV_DATA_STREAM_EXTRA3}
    assert mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT in g[mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS]  # SRx_EXT_STAT
    assert set(g[mavlink2.MAV_DATA_STREAM_POSITION]) == {mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                                         mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    others = {m for k, v in g.items() if k != mavlink2.MAV_DATA_STREAM_ALL for m in v}
    assert set(g[mavlink2.MAV_DATA_STREAM_ALL]) == others
