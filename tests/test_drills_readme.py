"""The README's drill table is generated from a drills report (gcs/drills/readme.py)."""

from __future__ import annotations

import json
from pathlib import Path

from gcs.drills.readme import BEGIN, END, README, main, render

_REPORT = {
    "passed": 1, "failed": 1, "wall_s": 612.0, "load_avg": {"start": [1.25, 1, 1], "end": [2.5, 2, 2]},
    "date_utc": "2026-12-18 23:59 UTC", "interrupted": False,
    "drills": [
        {"name": "gcs_stall_0.6s", "passed": False, "error": None, "expectations": [
            {"type": "error_max", "passed": False, "measured": 474.25, "bound": 5.0, "unit": "m",
             "detail": "max 474.25 m (sysid 3 at t = 30.00 s), t in [0, 12] s"},
            {"type": "decision_absent", "passed": True, "measured": 0, "bound": 0, "unit": "events",
             "detail": "no isolate (t in [0, 12] s)"}]},
        {"name": "isolate_rejoin", "passed": True, "error": None, "expectations": [
            {"type": "recovery", "passed": True, "measured": 17.5, "bound": 45.0, "unit": "s",
             "detail": "all within 5 m from t = 17.50 s (held 3 s)"}]},
        {"name": "never_flown", "passed": False, "error": "the formation did not settle", "expectations": []},
    ],
}


def test_render_shows_each_drill_with_its_measured_figures_and_bounds() -> None:
    block = render(_REPORT)
    assert block.startswith(BEGIN) and block.endswith(END)
    assert "| `gcs_stall_0.6s` | FAIL | max error 474.25 m (<= 5) **FAILED**; no isolate |" in block
    assert "| `isolate_rejoin` | PASS | back within bound at 17.5 s (by 45) |" in block
    assert "| `never_flown` | FAIL | not flown: the formation did not settle |" in block
    assert "1 of 3 drills passed; the matrix took 10.2 min (load average 1.25 at the start, 2.5 at the end)" \
        in block
    assert "2026-12-18 23:59 UTC" in block


def test_write_replaces_only_the_block(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n\n{BEGIN}\nold table\n{END}\n\nafter\n")
    report = tmp_path / "report.json"
    report.write_text(json.dumps(_REPORT))
    assert main([str(report), "--write", "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\nbefore\n\n" + BEGIN) and text.endswith(END + "\n\nafter\n")
    assert "old table" not in text and "`isolate_rejoin` | PASS" in text
    # twice is the same as once
    assert main([str(report), "--write", "--readme", str(readme)]) == 0
    assert readme.read_text() == text


def test_bad_input_is_exit_2(tmp_path: Path) -> None:
    assert main([str(tmp_path / "missing.json")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"drills": 3}')
    assert main([str(bad)]) == 2
    readme = tmp_path / "README.md"
    readme.write_text("no markers\n")
    good = tmp_path / "r.json"
    good.write_text(json.dumps(_REPORT))
    assert main([str(good), "--write", "--readme", str(readme)]) == 2


def test_the_readme_holds_one_generated_block() -> None:
    text = README.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
