"""``gcs compare``: the live_transient scenario flown on a loopback fleet and offline (the CLI as a
subprocess, bounded): the SITL ACE within 20 % of the offline ACE and the documented JSON keys; a bad
scenario path is one error line and exit 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.live_helpers import REPO

pytestmark = pytest.mark.slow

ENTRY_KEYS = {f"{v}_{a}" for v in ("L", "F1", "F2", "F3", "F4") for a in ("x", "z")}


def _compare(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "gcs.cli", "compare", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=env)


def test_compare_live_transient_sitl_within_20_percent_of_offline() -> None:
    """At most two runs: a run the simulator stalled in (it says so: ``valid`` false, physics steps
    skipped for lack of CPU) measures the machine, not the loop, and is flown again once."""
    for attempt in (1, 2):
        r = _compare("live_transient", "--json", "--quiet", timeout=150.0)
        assert r.returncode == 0, r.stderr[-3000:]
        out = json.loads(r.stdout)
        if out["valid"]:
            break
        print(f"attempt {attempt}: {out['invalid_reason']} (ratio {out['ratio']:.2f})")
    assert {"scenario", "sitl_ace", "offline_ace", "ratio", "window_s", "entries", "live", "fleet", "valid",
            "invalid_reason"} <= set(out)
    assert set(out["entries"]) == {"sitl", "offline"}
    assert set(out["entries"]["sitl"]) == ENTRY_KEYS == set(out["entries"]["offline"])
    assert {"ticks", "late_ticks", "skipped_ticks", "compute_p99_ms", "lateness_p99_ms"} <= set(out["live"])
    assert out["scenario"] == "live_transient" and out["window_s"] == [0.0, 40.0]
    print(f"live_transient: SITL ACE {out['sitl_ace']:.3f}, offline {out['offline_ace']:.3f}, ratio "
          f"{out['ratio']:.3f}; ticks {out['live']['ticks']} (skipped {out['live']['skipped_ticks']}), fleet "
          f"{out['fleet']}")
    assert out["valid"], out["invalid_reason"]
    assert out["ratio"] == pytest.approx(out["sitl_ace"] / out["offline_ace"])
    assert 0.8 <= out["ratio"] <= 1.2


def test_compare_bad_scenario_path_is_one_line_and_exit_2() -> None:
    r = _compare("no/such/scenario.toml", "--json", timeout=60.0)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("gcs: error:") and "no/such/scenario.toml" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
