"""MAVProxy on the ground station's forwarding port: it sees the whole fleet through ``gcs serve`` and its
commands reach the vehicle they target.

``mavproxy.py --master=udpin:127.0.0.1:PORT`` (the venv's, as a user would start it; commands on its
stdin, no display; ``--streamrate=-1`` so it does not re-rate the streams the ground station asked for).
The vehicles' modes are read by a probe the fleet streams to directly, not through the ground station.
"""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol.ardupilot import PlaneMode
from tests.live_helpers import (
    FORMATION_STARTED,
    LINK_LOST,
    PAPER_OFFSETS,
    Probe,
    Proc,
    free_udp_port,
    serve_config,
    start_fleet,
    start_gcs,
)

pytestmark = [pytest.mark.slow, pytest.mark.interop]

BIN = Path(sys.executable).parent
DETECTED = re.compile(r"Detected vehicle (\d+):(\d+) on link")


class MavProxy:
    """``mavproxy.py`` with stdin commands and its merged output read on a thread."""

    def __init__(self, port: int, workdir: Path) -> None:
        cmd = [sys.executable, str(BIN / "mavproxy.py"), f"--master=udpin:127.0.0.1:{port}",
               "--streamrate=-1", f"--state-basedir={workdir}", f"--logfile={workdir / 'mavproxy.tlog'}"]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, cwd=workdir, bufsize=1)
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))

    def _drain(self, timeout: float) -> None:
        try:
            self.lines.append(self._q.get(timeout=timeout))
            while True:
                self.lines.append(self._q.get_nowait())
        except queue.Empty:
            pass

    def wait_for(self, pred: object, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not pred(self.lines):  # type: ignore[operator]
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"MAVProxy: {what} not within {timeout} s; output:\n"
                                     + "\n".join(self.lines[-60:]))
            self._drain(min(remaining, 0.3))

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(5)
        self._reader.join(5.0)  # it ends at EOF; closing stdout under it would raise in the thread
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                f.close()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.kill()


def test_mavproxy_on_the_forward_port_sees_five_vehicles_and_sets_one_mode(
        tmp_path: Path, procs: list[Proc]) -> None:
    probe = Probe()
    tool_port = free_udp_port()
    mp = MavProxy(tool_port, tmp_path)
    try:
        report = tmp_path / "report.json"
        gcs, port = start_gcs("--config", str(serve_config(tmp_path, PAPER_OFFSETS)), "--listen",
                              "127.0.0.1:0", "--forward", f"127.0.0.1:{tool_port}", "--no-tlog",
                              "--report", str(report))
        procs.append(gcs)
        fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                  "--out", f"127.0.0.1:{probe.port}")
        procs.append(fleet)
        gcs.wait_line(FORMATION_STARTED, 20.0)
        mp.wait_for(lambda lines: {int(m.group(1)) for ln in lines if (m := DETECTED.search(ln))}
                    >= {1, 2, 3, 4, 5}, 30.0, "detected vehicles 1..5")
        detected = sorted({int(m.group(1)) for ln in mp.lines if (m := DETECTED.search(ln))})
        assert detected == [1, 2, 3, 4, 5], detected  # the fleet only (not the ground station itself)
        probe.wait(lambda p: len(p.mode) == 5 and all(m == int(PlaneMode.GUIDED) for m in p.mode.values()),
                   10.0, "every vehicle in GUIDED")
        t_cmd = time.monotonic()
        mp.send("vehicle 3")
        mp.send("mode LOITER")
        probe.wait(lambda p: p.mode.get(3) == int(PlaneMode.LOITER), 15.0, "vehicle 3 in LOITER")
        print(f"MAVProxy detected {detected}; vehicle 3 reported LOITER {time.monotonic() - t_cmd:.1f} s "
              "after the command")
        assert all(probe.mode[s] == int(PlaneMode.GUIDED) for s in (1, 2, 4, 5)), probe.mode
        assert gcs.stop(signal.SIGINT) == 0
        link = json.loads(report.read_text())["link"]
        assert link["from_tool"] >= 1 and link["forwarded_to_tool"] > 100, link
        assert not [ln for ln in gcs.out if LINK_LOST.match(ln)], gcs.text()
    finally:
        mp.close()
        probe.close()
