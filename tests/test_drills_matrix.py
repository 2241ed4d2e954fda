"""The drill matrix TOML: the shipped one is valid, bad fields are refused naming the field."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs.drills.matrix import DEFAULT_MATRIX, MatrixError, load_matrix, parse_matrix
from gcs.service.harness import REPO_ROOT

_DRILL = {"name": "d", "actions": [{"at_s": 0.0, "do": "cut", "sysid": 3}],
          "expect": [{"type": "decision_occurs", "kind": "link_lost", "sysid": 3}]}


def _with(**upd: object) -> dict[str, object]:
    return {"drill": [dict(_DRILL, **upd)]}


def test_the_shipped_matrix_has_every_drill_of_issue_13() -> None:
    drills = load_matrix(DEFAULT_MATRIX).drills()
    names = {d.name for d in drills}
    for n in ("leader_cut_2s", "leader_cut_5s", "leader_cut_15s", "follower_cut_1s", "follower_cut_8s",
              "follower_cut_30s", "two_followers_cut_8s", "gcs_stall_0.3s", "gcs_stall_0.6s", "gcs_stall_2s",
              "fleet_stall_0.3s", "fleet_stall_0.6s", "fleet_stall_2s", "operator_mode_loiter",
              "isolate_rejoin", "explicit_topology", "fault_mu_0.1", "fault_mu_0.5", "fault_failure",
              "rejoin_150m"):
        assert n in names
    # the budget: every drill flown to its horizon, plus ~8 s of start/settle/stop each, within 15 min
    assert sum(float(d.horizon_s or 0.0) + 8.0 for d in drills) <= 15 * 60
    assert all(d.vehicles == 5 and d.serve_args == [] for d in drills)  # the shipped defaults


def test_defaults_fill_a_drill_and_the_selections_resolve() -> None:
    m = parse_matrix({"defaults": {"horizon_s": 12.0}, **_with(actions=[
        {"at_s": 0.0, "do": "cut", "sysid": 3}, {"at_s": 1.0, "do": "restore", "sysid": 4}])})
    (d,) = m.drills()
    assert d.horizon_s == 12.0 and d.vehicles == 5
    assert d.select("others") == (2, 5) and d.select("targets") == (3, 4)
    assert d.select("all") == (1, 2, 3, 4, 5) and d.select([2]) == (2,)


@pytest.mark.parametrize(("raw", "field"), [
    (_with(bogus=1), "drill[0].bogus: unknown field"),
    ({"defaults": {"horizon": 3}, **_with()}, "defaults.horizon: unknown field"),
    (_with(actions=[{"at_s": 0.0, "do": "teleport", "sysid": 3}]), "drill[0].actions[0]"),
    (_with(actions=[{"at_s": -1.0, "do": "cut", "sysid": 3}]), "drill[0].actions[0].at_s"),
    (_with(actions=[{"at_s": 0.0, "do": "stall", "process": "gcs"}]), "drill[0].actions[0].duration_s"),
    (_with(actions=[{"at_s": 0.0, "do": "fault", "sysid": 3, "mu": 0.5, "failure": True}]),
     "drill[0].actions[0]: give either mu or failure"),
    (_with(expect=[{"type": "error_max", "max_m": -1.0}]), "drill[0].expect[0].max_m"),
    (_with(expect=[{"type": "error_max", "max_m": 5.0, "max": 3}]), "drill[0].expect[0].max: unknown field"),
    (_with(expect=[{"type": "recovery", "within_m": 5.0, "from_s": 9.0, "by_s": 3.0}]),
     "drill[0].expect[0]: by_s (3) is before from_s (9)"),
    (_with(expect=[{"type": "final_mode", "sysids": "some", "mode": "GUIDED"}]), "drill[0].expect[0].sysids"),
    (_with(expect=[]), "drill[0].expect"),
    (_with(horizon_s=2.0, actions=[{"at_s": 5.0, "do": "cut", "sysid": 3}]), "drill[0]: horizon_s (2)"),
    (_with(vehicles=3, actions=[{"at_s": 0.0, "do": "cut", "sysid": 4}]), "drill[0]: actions[0].sysid 4"),
    ({"drill": [_DRILL, _DRILL]}, "drill[1].name 'd' is used twice"),
    ({}, "drill: Field required"),
])
def test_bad_fields_are_refused_naming_the_field(raw: dict[str, object], field: str) -> None:
    with pytest.raises(MatrixError) as info:
        parse_matrix(raw, "m.toml")
    msg = str(info.value)
    assert msg.startswith("m.toml: ") and field in msg, msg
    assert "\n" not in msg


def test_a_window_past_the_horizon_is_refused() -> None:
    with pytest.raises(MatrixError, match=r"expect\[0\] \(error_max\) is decided at 40 s, after horizon_s"):
        parse_matrix(_with(expect=[{"type": "error_max", "max_m": 5.0, "to_s": 40.0}])).drills()
    with pytest.raises(MatrixError, match=r"expect\[0\] \(recovery\) is decided at 31 s"):
        parse_matrix(_with(expect=[{"type": "recovery", "within_m": 5.0, "by_s": 28.0}])).drills()


def test_only_names_unknown_drills() -> None:
    with pytest.raises(MatrixError, match="--only: no drill named 'nope'"):
        parse_matrix(_with()).drills(["nope"])


def _run(matrix: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "drills", "run", str(matrix), "--out", str(out)],
                          capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)


def test_cli_bad_matrix_is_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "m.toml"
    bad.write_text('[[drill]]\nname = "x"\nactions = [{ at_s = 0.0, do = "cut", sysid = 3 }]\n'
                   'expect = [{ type = "error_max", max_m = "far" }]\n')
    r = _run(bad, tmp_path / "o")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "drill[0].expect[0].max_m" in lines[0] and "Traceback" not in r.stderr
    broken = tmp_path / "broken.toml"
    broken.write_text("[[drill]\n")
    r = _run(broken, tmp_path / "o")
    assert r.returncode == 2 and "not valid TOML" in r.stderr and len(r.stderr.strip().splitlines()) == 1
