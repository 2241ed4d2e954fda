"""The rows of issue 14's table rerun from outside: ``gcs serve`` and a ``vehicle-sim`` fleet (real
processes, loopback, port 0), the attack from another socket or from a vehicle's own address.

* own address: the fleet streams through a transparent proxy (:class:`tests.live_helpers.LossyProxy`
  without loss or jitter), so the proxy's upstream socket for vehicle N *is* vehicle N's address at the
  ground station; the attack is sent from it (x = 3e38 and x = 1e9 claiming the leader, a 24 ms burst of
  a wrong follower position, every field at extreme values);
* another port: 100 Hz HEARTBEATs (LOITER) and positions claiming sysid 3, then a real 6 s cut;
* the host: the event log on /dev/full (a real ENOSPC), a stdout nobody reads.

Safe behaviour: the service alive and exit 0, every vehicle in GUIDED and within 5 m of its slot (from
the vehicles' own telemetry, through the forwarding port), the attack visible as an event.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.eventlog import read_events
from protocol.ardupilot import PlaneMode
from protocol.link import DatagramParser, Encoder
from protocol.mavlink import make_codec
from protocol.mavlink import mavlink2 as ml
from tests.live_helpers import (
    FORMATION_STARTED,
    LINK_LOST,
    LOOPBACK,
    PAPER_OFFSETS,
    REPO,
    LossyProxy,
    Probe,
    Proc,
    control,
    free_udp_port,
    start_fleet,
    start_gcs,
)

GUIDED = int(PlaneMode.GUIDED)


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    running: list[Proc] = []
    yield running
    for p in reversed(running):
        p.kill()


def _config(tmp_path: Path, extra: str = "") -> Path:
    rows = ", ".join(f"[{dn}, {de}]" for dn, de in PAPER_OFFSETS.values())
    f = tmp_path / "serve.toml"
    # the schema on (a healthy follower must not be isolated); no Zenoh (no shared port 7447)
    f.write_text(f"[control]\nh = [{rows}]\n[bus]\nenabled = false\n{extra}")
    return f


def _gcs(tmp_path: Path, probe: Probe, *extra: str) -> tuple[Proc, int]:
    return start_gcs("--config", str(_config(tmp_path)), "--listen", "127.0.0.1:0", "--forward",
                     f"127.0.0.1:{probe.port}", "--no-tlog", "--event-log", str(tmp_path / "events.jsonl"),
                     "--report", str(tmp_path / "report.json"), *extra)


def _converged(probe: Probe, timeout: float = 40.0) -> None:
    probe.wait(lambda p: len(p.pos) == 5 and max(p.formation_errors(PAPER_OFFSETS).values()) < 4.0, timeout,
               "every follower within 4 m")


def _hold(probe: Probe, seconds: float, gcs: Proc | None = None) -> float:
    """The worst formation error over ``seconds``, asserting every vehicle stays in GUIDED."""
    probe.wait(lambda p: len(p.mode) == 5, 5.0, "a HEARTBEAT of every vehicle")
    worst = 0.0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        worst = max(worst, *probe.formation_errors(PAPER_OFFSETS).values())
        now = time.monotonic()  # fresh telemetry: a dead ground station forwards nothing (stale = "fine")
        assert all(now - probe.heard.get(s, 0.0) < 1.0 for s in range(1, 6)), (
            probe.heard, gcs.text()[-3000:] if gcs is not None else "")
        assert all(probe.mode.get(s) == GUIDED for s in range(1, 6)), (
            probe.mode, gcs.text()[-3000:] if gcs is not None else "")
        time.sleep(0.05)
    return worst


def _kinds(tmp_path: Path) -> list[str]:
    return [e.kind for e in read_events(tmp_path / "events.jsonl")]


def test_extreme_telemetry_from_the_vehicles_own_addresses(tmp_path: Path, procs: list[Proc]) -> None:
    """Rows 1-3: x = 3e38 claiming the leader (exit 1 today), x = 1e9 (followers sent 16,640 km away),
    a 24 ms burst of a wrong follower position (a healthy follower isolated), then every field at
    +-3e38, 1e9, subnormal, NaN, inf; all from the vehicles' own addresses."""
    probe = Probe(PAPER_OFFSETS)
    proxy = LossyProxy(("127.0.0.1", 0), drop=0.0, jitter_s=0.0)
    try:
        gcs, port = _gcs(tmp_path, probe)
        procs.append(gcs)
        proxy.target = (LOOPBACK, port)
        fleet, ports, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{proxy.port}")
        procs.append(fleet)
        gcs.wait_line(FORMATION_STARTED, 30.0)
        _converged(probe)
        up = {s: proxy.up[(LOOPBACK, p)] for s, p in ports.items()}  # vehicle s's address at the GCS
        enc = {s: Encoder(make_codec(s, 1)) for s in (1, 3)}

        def inject(sysid: int, msg: ml.MAVLink_message) -> None:
            up[sysid].sendto(enc[sysid].encode(msg), (LOOPBACK, port))

        boot = int(probe.pos[1][0] * 1000)
        inject(1, ml.MAVLink_local_position_ned_message(boot, 3e38, 3e38, -100.0, 3e38, 0.0, 0.0))
        time.sleep(0.5)
        inject(1, ml.MAVLink_local_position_ned_message(boot + 500, 1e9, 0.0, -100.0, 31.0, 0.0, 0.0))
        time.sleep(0.5)
        _, n3, e3, vn3, ve3 = probe.pos[3]
        for k in range(2):  # 24 ms: two samples 40 m off
            b3 = int(probe.pos[3][0] * 1000) + 5
            inject(3, ml.MAVLink_local_position_ned_message(b3, n3 + 40.0, e3, -100.0, vn3, ve3, 0.0))
            time.sleep(0.012 * (k + 1))
        for x in (3e38, -3e38, 1e9, -1e9, 5e-324, math.nan, math.inf, -math.inf):
            for sysid in (1, 3):
                b = int(probe.pos[sysid][0] * 1000)
                inject(sysid, ml.MAVLink_local_position_ned_message(b, x, x, x, x, x, x))
                inject(sysid, ml.MAVLink_attitude_message(b, x, x, x, x, x, x))
                inject(sysid, ml.MAVLink_vfr_hud_message(x, x, 0, 50, x, x))
                inject(sysid, ml.MAVLink_named_value_float_message(b, b"THRUST", x))
            time.sleep(0.05)
        worst = _hold(probe, 10.0, gcs)
        far = [t for t in probe.target.values() if math.hypot(*t) > 5e3]
        print(f"own-address attack: worst formation error over the next 10 s {worst:.2f} m")
        assert worst < 5.0 and not far, gcs.text()[-3000:]
        assert gcs.proc.poll() is None, gcs.text()
        assert gcs.stop(signal.SIGINT) == 0, gcs.text()
        kinds = _kinds(tmp_path)
        assert "isolate" not in kinds and "link_lost" not in kinds, kinds
        gate = json.loads((tmp_path / "report.json").read_text())["gate"]
        assert gate["1"]["rejected"] >= 10 and gate["3"]["rejected"] >= 10, gate
        assert "implausible_telemetry" in kinds, kinds
    finally:
        proxy.close()
        probe.close()


class _Spoofer:
    """100 Hz HEARTBEATs (LOITER) and LOCAL_POSITION_NED claiming ``sysid`` from a socket of its own;
    counts the setpoints it is sent."""

    def __init__(self, target: tuple[str, int], sysid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.005)
        self.target = target
        self.enc = Encoder(make_codec(sysid, 1))
        self.parser = DatagramParser(make_codec(200, 1))
        self.setpoints = 0
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set():
            t = time.monotonic() - t0
            hb = ml.MAVLink_heartbeat_message(1, 3, 129, int(PlaneMode.LOITER), 4, 3)
            self.sock.sendto(self.enc.encode(hb), self.target)
            self.sock.sendto(self.enc.encode(ml.MAVLink_local_position_ned_message(
                int(t * 1000), 500.0, 500.0, -100.0, 0.0, 0.0, 0.0)), self.target)
            self.sent += 2
            try:
                data, _ = self.sock.recvfrom(65535)
                for m in self.parser.parse(data):
                    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                        self.setpoints += 1
            except (TimeoutError, OSError):
                pass
            time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def test_a_spoofer_on_another_port_neither_steals_setpoints_nor_hides_a_real_cut(
        tmp_path: Path, procs: list[Proc]) -> None:
    """Rows 4-5: 100 Hz spoofed HEARTBEATs (LOITER) and positions claiming sysid 3 from another local
    port (75 % of its setpoints went to the attacker, the vehicle isolated; a real 6 s cut hidden)."""
    probe = Probe(PAPER_OFFSETS)
    spoof: _Spoofer | None = None
    try:
        gcs, port = _gcs(tmp_path, probe)
        procs.append(gcs)
        fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                    "--control-port", "0")
        procs.append(fleet)
        assert ctl is not None
        gcs.wait_line(FORMATION_STARTED, 30.0)
        _converged(probe)
        spoof = _Spoofer((LOOPBACK, port), 3)
        worst = _hold(probe, 4.0)  # the spoofer alone changes nothing
        assert worst < 5.0
        mark = len(gcs.out)
        assert control(ctl, "cut 3").startswith("ok 3")
        t_cut = time.monotonic()
        lost = gcs.wait_line(re.compile(r"^gcs t=[\d.]+s: vehicle 3 link lost"), 3.0)
        seen_s = time.monotonic() - t_cut
        time.sleep(max(0.0, 6.0 - (time.monotonic() - t_cut)))
        assert control(ctl, "restore 3").startswith("ok")
        time.sleep(1.0)
        print(f"spoofer: {spoof.sent} frames, {spoof.setpoints} setpoints to it; the 6 s cut seen after "
              f"{seen_s:.2f} s ({lost.group(0)})")
        assert spoof.setpoints == 0
        assert seen_s < 1.0
        assert [ln for ln in gcs.out[mark:] if LINK_LOST.match(ln) and " vehicle 3 " not in ln] == []
        assert gcs.stop(signal.SIGINT) == 0, gcs.text()
        events = read_events(tmp_path / "events.jsonl")
        dups = [e for e in events if e.kind == "duplicate_sysid"]
        assert dups and all(e.sysid == 3 for e in dups)
        assert len(dups) <= 4  # rate-limited: one per 10 s, not one per frame
        rep = json.loads((tmp_path / "report.json").read_text())
        assert rep["link"]["rx_duplicate_sysid"] > 500 and rep["gate"]["3"]["duplicates"] > 500
    finally:
        if spoof is not None:
            spoof.close()
        probe.close()


def test_a_full_event_log_disk_and_a_stdout_nobody_reads(tmp_path: Path, procs: list[Proc]) -> None:
    """Rows: the event log's disk full (shutdown raised: exit 1, no --report) and nobody reads stdout
    (a blocking print on the event loop: one tick 10.6 s late, all LOITER). The event log is /dev/full
    (every write ENOSPC); stdout is a pipe nobody reads, filled by up to 500 status lines/s."""
    probe = Probe(PAPER_OFFSETS)
    report = tmp_path / "report.json"
    errf = (tmp_path / "stderr.txt").open("w")
    cfg = _config(tmp_path, "[status]\ninterval_s = 0.002\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    gcs_port = free_udp_port()  # nobody reads stdout: no "listening" line to wait for
    gcs = subprocess.Popen([sys.executable, "-m", "gcs.serve_cli", "serve", "--config", str(cfg), "--listen",
                            f"127.0.0.1:{gcs_port}", "--forward", f"127.0.0.1:{probe.port}", "--no-tlog",
                            "--event-log", "/dev/full", "--report", str(report), "--duration", "25"],
                           stdout=subprocess.PIPE, stderr=errf, cwd=REPO, env=env)
    try:
        fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{gcs_port}")
        procs.append(fleet)
        _converged(probe, 60.0)
        worst = _hold(probe, 8.0)
        assert worst < 5.0
        code = gcs.wait(90.0)
        errf.close()
        assert code == 0, (tmp_path / "stderr.txt").read_text()
        rep = json.loads(report.read_text())
        print(f"full disk + unread stdout: exit {code}, {rep['ticks']} ticks, late {rep['late_ticks']}, "
              f"lateness max {rep['lateness_max_ms']:.1f} ms, {rep['output_dropped_lines']} lines dropped, "
              f"{rep['event_log_errors']} event-log errors")
        assert rep["output_dropped_lines"] > 0 and rep["event_log_errors"] > 0
        assert rep["lateness_max_ms"] < 2000.0
        assert "Traceback" not in (tmp_path / "stderr.txt").read_text()
    finally:
        if gcs.poll() is None:
            gcs.kill()
            gcs.wait(10.0)
        if not errf.closed:
            errf.close()
        probe.close()
