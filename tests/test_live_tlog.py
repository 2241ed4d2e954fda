"""The session tlog of ``gcs serve`` reads in pymavlink's ``mavlogdump.py`` (run from the venv, as a user
would) and holds both directions: the vehicles' telemetry and the ground station's setpoints."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.live_helpers import FORMATION_STARTED, PAPER_OFFSETS, Proc, serve_config, start_fleet, start_gcs

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
LINE = re.compile(r"^\S+ \S+: (\w+) \{.*\} srcSystem=(\d+) srcComponent=\d+$")


def test_tlog_reads_in_mavlogdump_with_telemetry_and_setpoints(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    procs: list[Proc] = []
    try:
        gcs, port = start_gcs("--config", str(serve_config(tmp_path, PAPER_OFFSETS)), "--listen",
                              "127.0.0.1:0", "--no-forward", "--tlog-dir", str(logs), "--duration", "4")
        procs.append(gcs)
        fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}")
        procs.append(fleet)
        gcs.wait_line(FORMATION_STARTED, 20.0)
        gcs.wait_line(r"^gcs: stopped:", 30.0)  # --duration: the service ends by itself, tlog closed
        assert gcs.proc.wait(15) == 0, gcs.text()
    finally:
        for p in reversed(procs):
            p.kill()
    tlogs = sorted(logs.glob("*.tlog"))
    assert len(tlogs) == 1, tlogs
    dump = subprocess.run([sys.executable, str(BIN / "mavlogdump.py"), "--show-source", "--types",
                           "LOCAL_POSITION_NED,HEARTBEAT,SET_POSITION_TARGET_LOCAL_NED", str(tlogs[0])],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr[-2000:]
    counts: dict[tuple[str, int], int] = {}
    for line in dump.stdout.splitlines():
        m = LINE.match(line)
        if m is None:
            continue
        key = (m.group(1), int(m.group(2)))
        counts[key] = counts.get(key, 0) + 1
    print("mavlogdump: " + ", ".join(f"{t}@{s}: {n}" for (t, s), n in sorted(counts.items())))
    for s in range(1, 6):
        assert counts.get(("LOCAL_POSITION_NED", s), 0) >= 100  # 50 Hz telemetry over 4 s
        assert counts.get(("HEARTBEAT", s), 0) >= 2
    setpoints = sum(n for (t, s), n in counts.items() if t == "SET_POSITION_TARGET_LOCAL_NED" and s == 255)
    assert setpoints >= 5 * 150, counts  # ours: 50 Hz to each of 5 vehicles over ~4 s
    assert counts.get(("HEARTBEAT", 255), 0) >= 2  # the ground station's own heartbeat
