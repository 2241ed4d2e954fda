"""``gcs`` CLI: synth, offline table3 / run; bad scenario files exit 2 without a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import main
from gcs.offline.config import SCENARIO_DIR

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
