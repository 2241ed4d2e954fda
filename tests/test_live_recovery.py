"""The schema's stall and mode rules live: vehicle-sim + ``gcs serve`` processes on loopback, the
operator as a MAVLink tool on the ground station's forwarding port (issue 13, items 1 and 2)."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from protocol.ardupilot import PlaneMode
from protocol.mavlink import make_codec, mavlink2
from tests.live_helpers import Proc, control, start_fleet, start_gcs

pytestmark = pytest.mark.slow

STARTED = re.compile(r"^gcs: formation started")
GUIDED, LOITER = int(PlaneMode.GUIDED), int(PlaneMode.LOITER)


class Tool:
    """A MAVLink tool on the forwarding port: reads the forwarded telemetry, sends commands back."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = int(self.sock.getsockname()[1])
        self.codec = make_codec(250, 190)
        self.codec.robust_parsing = True
        self.gcs: tuple[str, int] | None = None
        self.mode: dict[int, int] = {}
        #: (rx s, sysid, n, e, vn, ve, vehicle time_boot s)
        self.pos: list[tuple[float, int, float, float, float, float, float]] = []

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self.gcs = (addr[0], addr[1])
            for msg in self.codec.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.mode[msg.get_srcSystem()] = int(msg.custom_mode)
                elif kind == "LOCAL_POSITION_NED":
                    self.pos.append((time.monotonic(), msg.get_srcSystem(), msg.x, msg.y, msg.vx, msg.vy,
                                     msg.time_boot_ms / 1000.0))

    @staticmethod
    def pump(seconds: float) -> None:
        """Let the reader thread collect for ``seconds``."""
        time.sleep(seconds)

    def worst_follower_error(self, since: float, spacing_m: float = 10.0) -> float:
        """Largest |p_k - p_leader - h_k| (m) over the positions received since ``since`` (monotonic),
        each follower's last sample moved along its velocity to the leader sample's time. Paired by the
        vehicles' own clock (one fleet: one simulated time), not by arrival: after a stall of the fleet
        the frames of one step arrive split around the resume, and by arrival a follower's last frame
        from before the stall would be held against the leader's first one after it."""
        last: dict[int, tuple[float, float, float, float, float]] = {}
        worst = 0.0
        for rx, sid, n, e, vn, ve, boot in self.pos:
            last[sid] = (boot, n, e, vn, ve)
            if sid != 1 or rx < since:
                continue
            for k in range(2, 6):
                f = last.get(k)
                if f is None or abs(boot - f[0]) > 0.1:
                    continue
                dt = boot - f[0]
                h = spacing_m * (k - 1)
                worst = max(worst, math.hypot(f[1] + f[3] * dt - n - h, f[2] + f[4] * dt - e - h))
        return worst

    def set_mode(self, sysid: int, mode: int) -> None:
        assert self.gcs is not None, "nothing forwarded yet"
        frame = mavlink2.MAVLink_command_long_message(
            sysid, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
            0, 0, 0, 0, 0).pack(self.codec)
        self.sock.sendto(frame, self.gcs)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def _start(tmp_path: Path, bus_endpoint: str | None = None) -> Iterator[dict[str, Any]]:
    tool = Tool()
    probe = Tool()  # the fleet's own telemetry, straight from vehicle-sim (not through the service)
    log = tmp_path / "events.jsonl"
    cfg = tmp_path / "serve.toml"
    fid = f"stall{os.getpid()}"
    bus = f"listen = ['{bus_endpoint}']" if bus_endpoint else "enabled = false"
    cfg.write_text(f"formation_id = '{fid}'\n[security]\nevent_log = '{log}'\n"
                   f"[status]\ninterval_s = 1.0\n[bus]\n{bus}\n")
    gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--forward",
                          f"127.0.0.1:{tool.port}", "--no-tlog")
    procs: list[Proc] = [gcs]
    try:
        fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                    "--out", f"127.0.0.1:{probe.port}", "--control-port", "0")
        procs.append(fleet)
        gcs.wait_line(STARTED, 30.0)
        yield {"gcs": gcs, "tool": tool, "log": log, "ctl": ctl, "probe": probe, "fleet": fleet, "fid": fid}
    finally:
        for p in reversed(procs):
            p.kill()
        tool.close()
        probe.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[dict[str, Any]]:
    yield from _start(tmp_path)


@pytest.fixture
def bus_rig(tmp_path: Path) -> Iterator[dict[str, Any]]:
    from tests.bus_support import endpoint, free_port

    ep = endpoint(free_port())
    for r in _start(tmp_path, ep):
        r["endpoint"] = ep
        yield r


def events(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines()]


def decisions(log: Path) -> list[tuple[str, int | None]]:
    """The schema's decisions and the service events that say something went wrong (the gate, a
    duplicate sysid, a vehicle or storage error); not the routine service events (started, acquired,
    a link verdict, a tool's command through the forwarding port)."""
    from protocol.messages import SERVICE_EVENT_KINDS

    skip = SERVICE_EVENT_KINDS - {"implausible_telemetry", "duplicate_sysid", "vehicle_error",
                                  "storage_error"}
    return [(e["kind"], e.get("sysid")) for e in events(log) if e["kind"] not in skip]


def test_a_sigstop_of_gcs_serve_is_one_common_mode_outage_and_nobody_is_lost(rig: dict[str, Any]) -> None:
    gcs, tool, log = rig["gcs"], rig["tool"], rig["log"]
    tool.pump(3.0)
    assert tool.mode == dict.fromkeys(range(1, 6), GUIDED), tool.mode
    # a loaded machine can stall the service by itself at start-up: judge what the SIGSTOP does
    before = len(events(log))
    t_stop = time.monotonic()
    os.kill(gcs.proc.pid, signal.SIGSTOP)
    time.sleep(0.6)
    os.kill(gcs.proc.pid, signal.SIGCONT)
    tool.mode.clear()
    tool.pump(4.0)
    new = events(log)[before:]
    ds = [(e["kind"], e.get("sysid")) for e in new if e["kind"] != "vehicle_lost"]
    print("decisions after a 0.6 s SIGSTOP:", ds, [e.get("detail") for e in new
                                                    if e["kind"] == "common_mode_outage"])
    assert ds == [("common_mode_outage", None)], (ds, gcs.text())
    (ev,) = [e for e in new if e["kind"] == "common_mode_outage"]
    assert ev["detail"]["source"] == "gcs" and 0.5 <= ev["detail"]["length_s"] <= 1.5, ev
    assert tool.mode == dict.fromkeys(range(1, 6), GUIDED), tool.mode  # everyone still in GUIDED
    # the followers hold their slots throughout (measured on the fleet's own telemetry)
    worst = rig["probe"].worst_follower_error(t_stop)
    print(f"worst follower error from the SIGSTOP on: {worst:.2f} m")
    assert worst < 5.0


def test_an_operator_mode_change_is_a_mode_change_never_a_lost_link(rig: dict[str, Any]) -> None:
    gcs, tool, log = rig["gcs"], rig["tool"], rig["log"]
    tool.pump(2.0)
    tool.set_mode(3, LOITER)
    m = gcs.wait_line(r"^gcs t=[\d.]+s: mode_change: follower 3 .*LOITER", 10.0)
    assert "not commanded by this ground station" in m.string
    tool.pump(4.0)
    assert tool.mode.get(3) == LOITER  # not fought: nobody put it back
    ds = [d for d in decisions(log) if d[0] != "common_mode_outage"]  # a loaded machine may stall
    assert ds == [("mode_change", 3)], ds
    (ev,) = [e for e in events(log) if e["kind"] == "mode_change"]
    assert ev["detail"]["mode_name"] == "LOITER" and 3 in ev["after"]["isolated"]
    assert not [ln for ln in gcs.out if "link_lost" in ln or "link lost" in ln], gcs.text()


def test_a_5_s_leader_cut_ends_with_everyone_in_guided_and_in_formation(rig: dict[str, Any]) -> None:
    """The leader falls to LOITER by its GUID_TIMEOUT during a 5 s cut; back, it is commanded to
    GUIDED, the reference re-synchronised, the followers handed back: all five in GUIDED and every
    vehicle within 5 m of its slot 35 s after the cut (the issue's bound is 60 s)."""
    gcs, tool, log = rig["gcs"], rig["tool"], rig["log"]
    tool.pump(2.0)
    assert control(rig["ctl"], "cut 1").startswith("ok")
    tool.pump(5.0)
    assert control(rig["ctl"], "restore 1").startswith("ok")
    gcs.wait_line(r"^gcs t=[\d.]+s: leader_restored", 15.0)
    tool.mode.clear()
    tool.pump(28.0)
    ds = [d for d in decisions(log) if d[0] != "common_mode_outage"]
    assert ds == [("leader_lost", 1), ("leader_restored", 1)], ds
    assert tool.mode == dict.fromkeys(range(1, 6), GUIDED), tool.mode
    worst = [ln for ln in gcs.out if "worst error" in ln][-1]  # over all five, leader included
    print("after a 5 s leader cut:", worst)
    m = re.search(r"worst error ([\d.]+) m", worst)
    assert m is not None and float(m.group(1)) < 5.0, gcs.text()


def test_a_sigstop_of_the_fleet_is_one_common_mode_outage_and_the_formation_holds(
        rig: dict[str, Any]) -> None:
    gcs, tool, log, fleet = rig["gcs"], rig["tool"], rig["log"], rig["fleet"]
    tool.pump(3.0)
    before = len(events(log))
    t_stop = time.monotonic()
    os.kill(fleet.proc.pid, signal.SIGSTOP)
    time.sleep(0.6)
    os.kill(fleet.proc.pid, signal.SIGCONT)
    tool.mode.clear()
    tool.pump(5.0)
    new = events(log)[before:]
    ds = [(e["kind"], e.get("sysid")) for e in new if e["kind"] != "vehicle_lost"]
    outages = [e["detail"] for e in new if e["kind"] == "common_mode_outage"]
    worst = rig["probe"].worst_follower_error(t_stop)
    print(f"fleet SIGSTOP 0.6 s: {ds} {outages}; worst follower error {worst:.2f} m")
    assert ds == [("common_mode_outage", None)], (ds, gcs.text())
    assert outages[0]["source"] == "fleet" and 0.3 <= outages[0]["length_s"] <= 1.5, outages
    assert tool.mode == dict.fromkeys(range(1, 6), GUIDED), tool.mode
    assert worst < 5.0


def test_gcs_cmd_isolate_then_rejoin_brings_the_vehicle_back_in_guided_within_5_m(
        bus_rig: dict[str, Any]) -> None:
    """The README's ``gcs cmd isolate 3; gcs cmd rejoin 3``: the isolation's LOITER is no lost link,
    the rejoin is accepted (its link is up), commands GUIDED, and the staged rejoin completes."""
    from gcs.bus.client import send_command
    from protocol.commands import IsolateCmd, RejoinCmd

    gcs, tool, log, r = bus_rig["gcs"], bus_rig["tool"], bus_rig["log"], bus_rig

    def cmd(c: Any) -> None:  # what `gcs cmd` sends, in this process (no interpreter start-up per command)
        reply = send_command(c, formation_id=r["fid"], connect=r["endpoint"], timeout_s=10.0)
        assert reply.ok, (reply.error, gcs.text())

    tool.pump(1.0)
    cmd(IsolateCmd(sysid=3))
    tool.pump(3.0)
    assert tool.mode.get(3) == LOITER
    cmd(RejoinCmd(sysid=3))
    gcs.wait_line(r"^gcs t=[\d.]+s: rejoin_complete: follower 3", 45.0)
    tool.mode.clear()
    t_done = time.monotonic()
    tool.pump(3.0)
    ds = [d for d in decisions(log) if d[0] not in ("common_mode_outage", "command_applied")]
    assert ds == [("operator_isolate", 3), ("operator_rejoin", 3), ("rejoin_complete", 3)], ds
    assert tool.mode == dict.fromkeys(range(1, 6), GUIDED), tool.mode
    worst = r["probe"].worst_follower_error(t_done)
    print(f"isolate + rejoin: worst follower error after the rejoin completed {worst:.2f} m")
    assert worst < 5.0


def test_a_1_s_follower_cut_resumes_at_once_without_a_loiter_cycle(rig: dict[str, Any]) -> None:
    gcs, tool, log = rig["gcs"], rig["tool"], rig["log"]
    tool.pump(2.0)
    t_cut = time.monotonic()
    assert control(rig["ctl"], "cut 4").startswith("ok")
    tool.pump(1.0)
    assert control(rig["ctl"], "restore 4").startswith("ok")
    gcs.wait_line(r"^gcs t=[\d.]+s: link_restored: follower 4", 10.0)
    tool.mode.clear()
    tool.pump(3.0)
    ds = [d for d in decisions(log) if d[0] != "common_mode_outage"]
    assert ds == [("link_lost", 4), ("link_restored", 4)], ds
    assert not [ln for ln in gcs.out if "commanded to" in ln], gcs.text()  # no mode command
    assert tool.mode == dict.fromkeys(range(1, 6), GUIDED), tool.mode
    worst = rig["probe"].worst_follower_error(t_cut)
    print(f"1 s cut of follower 4: worst follower error {worst:.2f} m")
    assert worst < 5.0
