"""``gcs`` CLI: synth, offline table3 / run; bad scenario files exit 2 without a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.scenario.config import SCENARIO_DIR

ROOT = Path(__file__).resolve().parent.parent


def _gcs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_table3_writes_files_with_schema(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["offline", "table3", "--out", str(tmp_path), "--no-plots"]) == 0
    doc = json.loads((tmp_path / "table3.json").read_text())
    rows = doc["rows"]
    assert len(rows) == 12
    keys = ["L_x", "L_z"] + [f"F{i}_{a}" for i in range(1, 5) for a in "xz"]
    for r in rows:
        assert r["method"] in ("FRFTC", "FLQR")
        assert r["scenario"] in ("2&5", "1&6", "2&6", "3&6", "1&3&6", "2&3&6")
        assert list(r["entries"]) == keys and isinstance(r["ace"], float)
    csv_lines = (tmp_path / "table3.csv").read_text().splitlines()
    assert csv_lines[0].split(",") == ["method", "scenario", *keys, "ace"] and len(csv_lines) == 13
    md = (tmp_path / "table3.md").read_text()
    assert "| FRFTC | 2&5 |" in md and "ACE" in md
    captured = capsys.readouterr()
    assert "[gcs]" in captured.err  # progress on stderr
    assert not list(tmp_path.glob("*.png"))


def test_run_scenario_with_plots(tmp_path: Path) -> None:
    assert main(["offline", "run", str(SCENARIO_DIR / "fig14_cut.toml"), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "result.json").read_text())
    assert [r["method"] for r in doc["rows"]] == ["FRFTC"]
    assert doc["rows"][0]["scenario"] == "fig14_cut" and "F4_z" in doc["rows"][0]["entries"]
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(p.stat().st_size > 10_000 for p in pngs)


def test_run_table_row_has_both_methods(tmp_path: Path) -> None:
    assert (
        main(["offline", "run", str(SCENARIO_DIR / "row_3_6.toml"), "--out", str(tmp_path), "--no-plots"])
        == 0
    )
    rows = json.loads((tmp_path / "result.json").read_text())["rows"]
    assert sorted(r["method"] for r in rows) == ["FLQR", "FRFTC"]


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ('name = "x"\n[sim]\ndt_s = "fast"\n', "sim.dt_s"),
        ('name = "x"\n[faults]\nstart_s = -3\n', "faults.start_s"),
        ('name = "x"\ncolour = "red"\n', "colour"),
        ('description = "no name"\n', "name"),
        ("name = [1,\n", "TOML syntax error"),
    ],
)
def test_bad_scenario_exit_2_names_field(tmp_path: Path, content: str, needle: str) -> None:
    p = tmp_path / "broken.toml"
    p.write_text(content)
    res = _gcs("offline", "run", str(p), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    assert "broken.toml" in res.stderr and needle in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_missing_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["offline", "run", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "nope.toml" in err and "Traceback" not in err


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert main(["offline"]) == 2
    assert main(["offline", "table3"]) == 2  # --out is required
    assert main(["synth", "--lambda-lo", "3", "--lambda-hi", "1"]) == 2
    capsys.readouterr()


def test_synth_json_and_paper_lmi(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["synth", "--json", "--paper-lmi"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["K"]) == 2 and all(len(r) == 4 for r in doc["K"])
    assert len(doc["L"]) == 4 and all(len(r) == 2 for r in doc["L"])
    assert doc["lambda_interval"] == [0.1, 5.5] and doc["status"] == "optimal"
    assert doc["gamma"] > 0 and doc["solve_time_s"] >= 0
    assert doc["paper_lmi"]["feasible"] is False and doc["paper_lmi"]["reason"]
    assert main(["synth", "--paper-lmi"]) == 0
    out = capsys.readouterr().out
    assert "gamma" in out and "Theorem 2" in out and "reason" in out


# --- output directory, checked before anything runs ----------------------------------------------
@pytest.mark.parametrize("command", ["run", "table3"])
def test_out_that_is_a_file_is_refused_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    target = tmp_path / "taken"
    target.write_text("not a directory")
    scen = [str(SCENARIO_DIR / "row_3_6.toml")] if command == "run" else []
    assert main(["offline", command, *scen, "--out", str(target), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and str(target) in err and "not a directory" in err, err
    assert "batch" not in err  # refused before simulating
    assert target.read_text() == "not a directory"


# /proc itself exists and is a directory, but nothing can be written there
@pytest.mark.parametrize("out", ["/proc/nope", "/proc/self/nope/deeper", "/proc"])
def test_out_that_cannot_be_created_is_refused(out: str) -> None:
    res = _gcs("offline", "table3", "--out", out, "--no-plots")
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and out in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr


# --- explicit gains: checked against the visited spectra; divergence is reported as JSON null ----
UNSTABLE = 'name = "unstable"\ntable2 = [1]\nmethods = ["FRFTC"]\n[control]\nK = [[10,0,0,0],[0,10,0,0]]\n'
STABLE = (
    'name = "handmade"\ntable2 = [1, 6]\nmethods = ["FRFTC"]\n[control]\nK = [[-10,0,-20,0],[0,-0.3,0,-1]]\n'
)


def _strict_json(text: str) -> object:
    def _no_constant(name: str) -> object:
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=_no_constant)


def test_explicit_unstable_gain_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "unstable.toml"
    p.write_text(UNSTABLE)
    res = _gcs("offline", "run", str(p), "--out", str(tmp_path / "o"), "--no-plots")
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and "RuntimeWarning" not in res.stderr
    err = res.stderr.strip().splitlines()[-1]
    # which eigenvalue of H (or the leader's lam = 1) and which closed-loop pole
    assert "unstable.toml" in err and "lam = 1" in err and "leader" in err, err
    assert "pole +5.605" in err and "--allow-unstable" in err, err
    assert not (tmp_path / "o" / "result.json").exists()


def test_allowed_unstable_run_writes_valid_json_and_fails(tmp_path: Path) -> None:
    p = tmp_path / "unstable.toml"
    p.write_text(UNSTABLE)
    out = tmp_path / "o"
    res = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-m", "gcs.cli", "offline", "run", str(p),
         "--out", str(out), "--no-plots", "--allow-unstable"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr and "nan" not in res.stdout.lower(), res.stdout + res.stderr
    assert "diverged" in res.stderr
    doc = _strict_json((out / "result.json").read_text())
    assert isinstance(doc, dict)
    (row,) = doc["rows"]
    assert row["ace"] is None and row["entries"]["F1_x"] is None
    assert 0.0 < row["diverged_at_s"] < 40.0
    assert row["stability"]["stable"] is False


def test_explicit_stable_gain_runs(tmp_path: Path) -> None:
    p = tmp_path / "handmade.toml"
    p.write_text(STABLE)
    assert main(["offline", "run", str(p), "--out", str(tmp_path / "o"), "--no-plots"]) == 0
    (row,) = _strict_json((tmp_path / "o" / "result.json").read_text())["rows"]  # type: ignore[index]
    assert row["diverged_at_s"] is None and row["ace"] > 0
    assert row["stability"]["stable"] is True and row["stability"]["max_real_pole"] < 0


def test_cross_field_error_names_the_field(tmp_path: Path) -> None:
    p = tmp_path / "ff.toml"
    p.write_text('name = "x"\n[faults]\nfaulted_followers = [9]\n')
    res = _gcs("offline", "run", str(p), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "faults.faulted_followers" in res.stderr and "<root>" not in res.stderr, res.stderr
