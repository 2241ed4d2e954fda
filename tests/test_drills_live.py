"""``gcs drills run`` end to end on a 2-drill matrix of short drills (a 1 s follower cut, an isolate +
rejoin): the harness starts and stops its own formations, and its report, table and figures agree.

It asserts the harness (what was done, seen, written and cleaned up), not today's schema outcomes."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.service.harness import REPO_ROOT

pytestmark = pytest.mark.xdist_group("live")  # one live set-up at a time (as tests/test_live_*.py)

MATRIX = """
# --reacquire: this test is about the harness; a formation that a host stall breaks at its start
# (every link "lost" at once on a loaded machine: issue 13 item 2, the schema's) then comes back and settles
[defaults]
horizon_s = 8.0
settle_timeout_s = 30.0
serve_args = ["--reacquire"]

[[drill]]
name = "cut_1s"
actions = [{ at_s = 0.0, do = "cut", sysid = 3 }, { at_s = 1.0, do = "restore", sysid = 3 }]
expect = [
  { type = "decision_occurs", kind = "link_lost", sysid = 3 },
  { type = "error_max", sysids = "others", max_m = 5.0 },
  { type = "final_mode", sysids = "all", mode = "GUIDED", from_s = 1.0 },
]

[[drill]]
name = "isolate_rejoin"
horizon_s = 10.0
actions = [{ at_s = 0.0, do = "isolate", sysid = 3 }, { at_s = 3.0, do = "rejoin", sysid = 3 }]
expect = [
  { type = "command_ok" },
  { type = "decision_occurs", kind = "operator_isolate", sysid = 3 },
  { type = "recovery", sysids = [3], within_m = 5.0, from_s = 3.0, by_s = 6.0, hold_s = 1.0 },
]
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_two_drill_matrix_end_to_end(tmp_path: Path) -> None:
    matrix = tmp_path / "m.toml"
    matrix.write_text(MATRIX)
    out = tmp_path / "out"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "drills", "run", str(matrix), "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    wall = time.monotonic() - t0
    print(r.stderr[-3000:])
    assert wall <= 90.0, f"the 2-drill matrix took {wall:.0f} s"
    assert "Traceback" not in r.stderr
    doc = json.loads((out / "report.json").read_text())
    drills = doc["drills"]
    assert [d["name"] for d in drills] == ["cut_1s", "isolate_rejoin"]
    # exit code, counts and per-drill verdicts agree
    assert doc["passed"] + doc["failed"] == 2
    assert r.returncode == (0 if doc["failed"] == 0 else 1)
    assert doc["interrupted"] is False and len(doc["load_avg"]["start"]) == 3
    md = (out / "report.md").read_text()
    for d in drills:
        assert d["error"] is None, d["error"]  # both were flown
        exps = d["expectations"]
        assert len(exps) == 3 and all(e["passed"] in (True, False) for e in exps)  # all decided
        assert d["passed"] == all(e["passed"] for e in exps)
        # one table row per expectation, with its verdict
        rows = [ln for ln in md.splitlines() if ln.startswith(f"| {d['name']} |")]
        assert len(rows) == 3
        assert all(("PASS" if d["passed"] else "FAIL") in row for row in rows)
        png = out / d["figure"]
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        # the processes were started and stopped cleanly, in the drill's own folder
        folder = Path(d["out_dir"])
        assert (folder / "events.jsonl").is_file() and list(folder.glob("*.tlog"))
        serve_out = (folder / "serve.stdout").read_text()
        assert re.search(r"listening udp 127\.0\.0\.1:\d+", serve_out)
        assert "zenoh peer: peer listen tcp/127.0.0.1:" in serve_out
        assert d["crosscheck"]["exit_codes"] == {"fleet": 0, "serve": 0}
        # what was seen: every vehicle's mode, the forwarding port's traffic, the bus's events = the log's
        assert set(d["final_modes"]) == {"1", "2", "3", "4", "5"}
        assert d["crosscheck"]["forwarded_frames"] > 1000
        assert d["crosscheck"]["on_bus_not_in_log"] == [] and d["crosscheck"]["in_log_not_on_bus"] == []
        # the published error and the one measured on the forwarding port agree (median within 0.5 m)
        assert d["crosscheck"]["error_residual_p50_m"] < 0.5
        assert d["settle_s"] is not None and d["timings_s"]["observed_s"] <= 10.0 + 2.0
    cut, iso = drills
    assert [a["result"] for a in cut["actions"]] == ["ok 3 SIM_LINK_CUT 1", "ok 3"]
    assert any(x["kind"] == "link_lost" and x["sysid"] == 3 for x in cut["decisions"])
    assert [c["command"] for c in iso["commands"]] == ["isolate 3", "rejoin 3"]
    assert iso["commands"][0]["ok"] is True  # isolate is accepted on every branch
    # no process of ours is left behind
    pids = [p for d in drills for p in d["crosscheck"]["pids"].values()]
    assert len(pids) == 4 and not any(_alive(p) for p in pids)
