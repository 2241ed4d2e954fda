"""protocol.link.tlog: a .tlog written by TlogWriter reads back in pymavlink and in mavlogdump.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocol import mavlink as mav
from protocol.link import Encoder, TlogWriter
from protocol.mavlink import mavlink2 as ml

T0 = 1_700_000_000.25  # Unix s
MAVLOGDUMP = Path(sys.executable).with_name("mavlogdump.py")


def _frames() -> list[tuple[bytes, float, str, int]]:
    """(frame, unix time, type, source sysid): vehicle telemetry and GCS setpoints, both directions."""
    vehicle = Encoder(mav.make_codec(1, 1))
    gcs = Encoder(mav.make_codec(255, 190, signing_key=bytes(range(32)), initial_timestamp=5))
    out = []
    for k in range(5):
        t = T0 + 0.02 * k
        lpn = ml.MAVLink_local_position_ned_message(20 * k, k, -k, -100.0, 31.4, 0, 0)
        out.append((vehicle.encode(lpn), t, "LOCAL_POSITION_NED", 1))
        out.append((gcs.encode(ml.MAVLink_set_position_target_local_ned_message(
            20 * k, 1, 1, ml.MAV_FRAME_LOCAL_NED, mav.TYPE_MASK_POS_VEL, k + 1.0, 0, -100, 31.4, 0, 0,
            0, 0, 0, 0, 0)), t + 0.001, "SET_POSITION_TARGET_LOCAL_NED", 255))
    return out


def _write(path: Path) -> list[tuple[bytes, float, str, int]]:
    frames = _frames()
    with TlogWriter(path) as tlog:
        for frame, t, _, _ in frames[:6]:
            tlog.write(frame, t)
        # a coalesced telemetry datagram (several frames): split into one record per frame
        rest = frames[6:]
        assert tlog.write_datagram(b"".join(f for f, _, _, _ in rest), rest[0][1]) == len(rest)
        assert tlog.records == len(frames)
    assert tlog.closed
    return frames[:6] + [(f, rest[0][1], n, s) for f, _, n, s in rest]


def test_tlog_reads_back_in_pymavlink(tmp_path: Path) -> None:
    from pymavlink import mavutil

    path = tmp_path / "session.tlog"
    expected = _write(path)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (m := conn.recv_msg()) is not None:
        got.append((m.get_type(), m.get_srcSystem(), m._timestamp, bytes(m.get_msgbuf())))
    conn.close()
    assert [(n, s) for n, s, _, _ in got] == [(n, s) for _, _, n, s in expected]
    assert [b for _, _, _, b in got] == [f for f, _, _, _ in expected]
    for (_, _, ts, _), (_, t, _, _) in zip(got, expected, strict=True):
        assert ts == pytest.approx(t, abs=2e-6)


def test_tlog_reads_back_in_mavlogdump(tmp_path: Path) -> None:
    path = tmp_path / "session.tlog"
    expected = _write(path)
    assert MAVLOGDUMP.exists(), MAVLOGDUMP
    out = subprocess.run([sys.executable, str(MAVLOGDUMP), "--format", "json", "--show-source", str(path)],
                         capture_output=True, text=True, timeout=60, check=True)
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [(r["meta"]["type"], r["meta"]["srcSystem"]) for r in rows] == [(n, s) for _, _, n, s in expected]
    for r, (_, t, _, _) in zip(rows, expected, strict=True):
        assert r["meta"]["timestamp"] == pytest.approx(t, abs=2e-6)
    setpoints = [r["data"] for r in rows if r["meta"]["type"] == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [sp["x"] for sp in setpoints] == [1.0, 2.0, 3.0, 4.0, 5.0]


def test_two_frames_in_one_record_would_not_read_back(tmp_path: Path) -> None:
    """Why write_datagram splits: pymavlink reads one frame per timestamp."""
    import struct

    from pymavlink import mavutil

    frames = [f for f, _, _, _ in _frames()[:4]]
    path = tmp_path / "joined.tlog"
    path.write_bytes(struct.pack(">Q", int(T0 * 1e6)) + b"".join(frames))
    conn = mavutil.mavlink_connection(str(path))
    n = 0
    while conn.recv_msg() is not None:
        n += 1
    conn.close()
    assert n < len(frames)


def test_writer_refuses_writes_after_close_and_appends_on_request(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    frame = _frames()[0][0]
    w = TlogWriter(path)
    w.write(frame, T0)
    w.flush()
    assert path.stat().st_size == 8 + len(frame)
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write(frame, T0)
    with TlogWriter(path, append=True) as w2:
        w2.write(frame, T0 + 1)
        with pytest.raises(ValueError, match="unix_time_s"):
            w2.write(frame, -1.0)
    assert path.stat().st_size == 2 * (8 + len(frame))
