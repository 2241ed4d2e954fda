"""Interop: MAVProxy (headless) against one simulated vehicle, and pymavlink's mavlogdump on its tlog.

MAVProxy runs with its default modules, commands fed on stdin; it needs no display. It is judged by
its output (it may exit non-zero even on a clean stop). Bounded in time; processes killed in finally.
"""

from __future__ import annotations

import importlib.util
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import LOOPBACK, FleetProcess, require_tool

pytestmark = [pytest.mark.interop, pytest.mark.timeout(90)]

BIN = Path(sys.executable).parent
PLANE_LOITER, PLANE_GUIDED = 12, 15  # ArduPlane custom modes


def _mavproxy_missing() -> str:
    """Why MAVProxy cannot run here ("" when it can)."""
    if importlib.util.find_spec("MAVProxy") is None:
        return "MAVProxy is not installed (pip install --no-deps 'MAVProxy>=1.8.70'; make test does)"
    if not (BIN / "mavproxy.py").exists():
        return f"MAVProxy is installed but {BIN / 'mavproxy.py'} is missing"
    return ""


class _Lines:
    """Reads a process's merged output on a thread; wait for a regex with a timeout."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.q: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.q.put(line.rstrip("\n"))

    def wait(self, pattern: str, timeout: float) -> re.Match[str]:
        rx = re.compile(pattern)
        for line in self.all:
            if (m := rx.search(line)) is not None:
                return m
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                tail = "\n".join(self.all[-60:])
                raise AssertionError(f"MAVProxy never printed /{pattern}/; output:\n{tail}")
            try:
                line = self.q.get(timeout=min(remaining, 0.5))
            except queue.Empty:
                continue
            self.all.append(line)
            if (m := rx.search(line)) is not None:
                return m


def _tlog_fixed_wing_modes(tlog: Path) -> set[int]:
    """custom_mode of every fixed-wing HEARTBEAT in the tlog so far (a partial last record is ignored)."""
    from pymavlink import mavutil

    if not tlog.exists():
        return set()
    conn = mavutil.mavlink_connection(str(tlog))
    try:
        modes = set()
        while (m := conn.recv_match(type="HEARTBEAT")) is not None:
            if m.type == 1:  # MAV_TYPE_FIXED_WING: the vehicle, not MAVProxy's own GCS heartbeat
                modes.add(int(m.custom_mode))
        return modes
    finally:
        conn.close()


def test_mavproxy_detects_reads_params_and_logs(fleet_process_factory: Any, tmp_path: Path) -> None:
    require_tool(_mavproxy_missing())
    fp: FleetProcess = fleet_process_factory("--count", "1", "--base-port", "0", "--no-out",
                                             "--duration", "80")
    port = fp.ports[1]
    tlog = tmp_path / "x.tlog"
    cmd = [sys.executable, str(BIN / "mavproxy.py"), f"--master=udpout:{LOOPBACK}:{port}",
           f"--logfile={tlog}", f"--state-basedir={tmp_path}"]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=tmp_path, bufsize=1)
    try:
        out = _Lines(proc)

        def send(line: str) -> None:
            assert proc.stdin is not None
            proc.stdin.write(line + "\n")
            proc.stdin.flush()

        out.wait(r"Detected vehicle 1:1", timeout=20)
        out.wait(r"GUIDED", timeout=10)
        n = int(out.wait(r"Received (\d+) parameters", timeout=30).group(1))
        assert n >= 15
        send("param show GUID_TIMEOUT")
        out.wait(r"GUID_TIMEOUT\s+3(\.0)?\b", timeout=10)
        send("param set GUID_TIMEOUT 2.5")
        out.wait(r"GUID_TIMEOUT = 2\.5", timeout=10)
        send("mode LOITER")
        out.wait(r"Mode LOITER", timeout=10)
        # MAVProxy's log writer flushes on its own schedule: poll the tlog until it holds the vehicle's
        # LOITER heartbeat (everything up to the mode change is then on disk)
        deadline = time.monotonic() + 15
        while PLANE_LOITER not in (modes := _tlog_fixed_wing_modes(tlog)):
            assert time.monotonic() < deadline, f"tlog never showed LOITER: modes {sorted(modes)}"
            time.sleep(0.1)
        send("exit")
        try:
            proc.wait(3)
        except subprocess.TimeoutExpired:
            proc.terminate()  # MAVProxy's exit may linger on its module threads
            try:
                proc.wait(3)
            except subprocess.TimeoutExpired:
                proc.kill()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        if proc.stdin is not None:
            proc.stdin.close()
        if proc.stdout is not None:
            proc.stdout.close()
    print(f"MAVProxy: Received {n} parameters; exit code {proc.returncode}")
    assert tlog.exists() and tlog.stat().st_size > 1000
    dump = subprocess.run([sys.executable, str(BIN / "mavlogdump.py"), "--types", "HEARTBEAT", str(tlog)],
                          capture_output=True, text=True, timeout=30)
    assert dump.returncode == 0, dump.stderr
    hb = [line for line in dump.stdout.splitlines() if "HEARTBEAT" in line and "type : 1," in line]
    assert hb, dump.stdout[:2000]  # MAV_TYPE_FIXED_WING heartbeats from the vehicle
    assert any(f"custom_mode : {PLANE_GUIDED}," in line for line in hb)  # GUIDED (ArduPlane number)
    assert any(f"custom_mode : {PLANE_LOITER}," in line for line in hb)  # after "mode LOITER"
