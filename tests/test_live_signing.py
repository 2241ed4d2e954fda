"""A signed fleet (``--signing-key`` on both sides): the vehicles fly the ground station's signed setpoints,
refuse an unsigned one from a third socket, and 10,000 garbage datagrams into the ground station's port
leave the formation as it was. Real processes on loopback; the formation, the vehicles' position targets
and modes are measured by a probe the fleet streams to directly.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol.ardupilot import PlaneMode
from protocol.mavlink import make_codec, mavlink2
from tests.live_helpers import (
    FORMATION_STARTED,
    LINK_LOST,
    LOOPBACK,
    PAPER_OFFSETS,
    Probe,
    Proc,
    fleet_stats,
    serve_config,
    start_fleet,
    start_gcs,
)

pytestmark = pytest.mark.slow

N_GARBAGE = 10_000
FAR = 5000.0  # m: where the injected setpoint would send the vehicle


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.kill()


def _wait_for(pred: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.1)


def _garbage(n: int, seed: int = 7) -> list[bytes]:
    """Random bytes, truncated frames and frames with a broken CRC (each a third), claiming fleet sysids:
    what a fuzzer or a broken radio sends."""
    rng = random.Random(seed)
    codecs = {s: make_codec(s, 1) for s in range(1, 6)}
    out: list[bytes] = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            out.append(rng.randbytes(rng.randint(1, 280)))
            continue
        s = rng.randint(1, 5)
        msg = mavlink2.MAVLink_local_position_ned_message(rng.randint(0, 2**31), rng.uniform(-1e4, 1e4),
                                                          rng.uniform(-1e4, 1e4), -100.0, 31.4, 0.0, 0.0)
        frame = bytearray(msg.pack(codecs[s]))
        if kind == 1:
            out.append(bytes(frame[:rng.randint(1, len(frame) - 1)]))
        else:
            frame[-1] ^= 0x5A  # CRC high byte
            out.append(bytes(frame))
    return out


def test_signed_fleet_flies_rejects_unsigned_setpoints_and_survives_garbage(
        tmp_path: Path, procs: list[Proc]) -> None:
    key = tmp_path / "fleet.key"
    key.write_text(os.urandom(32).hex() + "\n")
    key.chmod(0o600)
    offsets = dict(PAPER_OFFSETS)
    offsets[3] = (30.0, 20.0)  # 10 m from where it starts: it only gets there on accepted setpoints
    probe = Probe(offsets)
    try:
        report = tmp_path / "report.json"
        gcs, port = start_gcs("--config", str(serve_config(tmp_path, offsets)), "--listen", "127.0.0.1:0",
                              "--no-forward", "--no-tlog", "--signing-key", str(key), "--report", str(report))
        procs.append(gcs)
        fleet, ports, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                        "--out", f"127.0.0.1:{probe.port}", "--control-port", "0",
                                        "--signing-key", str(key))
        procs.append(fleet)
        assert ctl is not None
        gcs.wait_line(FORMATION_STARTED, 20.0)
        probe.wait(lambda p: len(p.pos) == 5 and max(p.formation_errors(offsets).values()) < 4.0, 40.0,
                   "the signed formation within 4 m (follower 3 moved 10 m)")
        st = fleet_stats(ctl)["vehicles"]
        assert all(st[s]["setpoints_accepted"] >= 100 for s in range(1, 6)), st
        assert all(st[s]["rx_unsigned_rejected"] == 0 for s in range(1, 6))

        # -- an unsigned setpoint from a third socket, straight to vehicle 2's own port, claiming the GCS
        rogue = make_codec(255, 190)  # the ground station's ids, no key
        before = st[2]["rx_unsigned_rejected"]
        seen_before = probe.targets_seen.get(2, 0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((LOOPBACK, 0))
            for k in range(20):
                msg = mavlink2.MAVLink_set_position_target_local_ned_message(
                    k, 2, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0x09C0, FAR, FAR, -100.0, 30.0, 0.0, 0.0,
                    0.0, 0.0, 0.0, 0.0, 0.0)
                s.sendto(msg.pack(rogue), (LOOPBACK, ports[2]))
                time.sleep(0.02)  # pacing over 0.4 s: the vehicle gets the chance to fly each one
        _wait_for(lambda: fleet_stats(ctl)["vehicles"][2]["rx_unsigned_rejected"] >= before + 20, 5.0,
                  "20 unsigned frames counted as rejected by vehicle 2")
        probe.wait(lambda p: p.targets_seen.get(2, 0) >= seen_before + 10, 5.0,
                   "vehicle 2's position targets")
        tn, te = probe.target[2]
        assert abs(tn) < 1000.0 and abs(te) < 1000.0, (tn, te)  # still the ground station's target
        assert probe.mode[2] == int(PlaneMode.GUIDED)

        # -- 10,000 garbage datagrams into the ground station's port
        junk = _garbage(N_GARBAGE)
        mark = len(probe.errors)
        t0 = time.monotonic()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((LOOPBACK, 0))
            for i, d in enumerate(junk):
                s.sendto(d, (LOOPBACK, port))
                if i % 100 == 99:
                    time.sleep(0.02)  # pacing (~3 s in all): a flood the kernel buffer does not drop
        flood_s = time.monotonic() - t0
        probe.wait(lambda p: p.errors[-1][0] > time.monotonic() - 0.1 and len(p.errors) > mark + 150, 10.0,
                   "3 s of samples after the flood")
        during = [max(e.values()) for t, e in list(probe.errors)[mark:]]
        assert during, "no samples during the flood"
        print(f"signed: 20 unsigned setpoints rejected; {N_GARBAGE} garbage datagrams in {flood_s:.1f} s, "
              f"worst formation error during and after {max(during):.2f} m over {len(during)} samples")
        assert max(during) < 5.0, gcs.text()
        assert gcs.stop(signal.SIGINT) == 0
        rep = json.loads(report.read_text())
        link = rep["link"]
        print(f"ground station ticks {rep['ticks']}, late {rep['late_ticks']}, "
              f"skipped {rep['skipped_ticks']}")
        junk_seen = link["rx_invalid_datagrams"] + link["rx_dropped_overflow"]
        print("ground station counters: " + ", ".join(f"{k}={v}" for k, v in link.items() if v))
        # the garbage was seen and refused (the rest dropped by the kernel under load), none accepted
        assert junk_seen >= 0.8 * N_GARBAGE, link
        assert link["rx_bad_crc"] > 0 and link["rx_truncated"] > 0 and link["rx_bad_data"] > 0, link
        assert link["rx_unsigned_rejected"] == 0, link  # the garbage carried no valid (unsigned) frame
        assert not [ln for ln in gcs.out if LINK_LOST.match(ln)], gcs.text()
    finally:
        probe.close()
