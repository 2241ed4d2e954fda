"""Reports: the Markdown tables are well formed, and README.md's Table 3 is the one a fresh run prints."""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import main as gcs_main
from gcs.offline import readme
from gcs.offline.table3 import run_table3

ROOT = Path(__file__).resolve().parent.parent


def _cells(line: str) -> list[str]:
    """GitHub-flavoured Markdown table row -> cells (a pipe inside a cell must be escaped as \\|)."""
    s = line.strip()
    assert s.startswith("|") and s.endswith("|") and not s.endswith("\\|"), line
    return [c.strip() for c in re.split(r"(?<!\\)\|", s[1:-1])]


def _tables(text: str) -> list[list[list[str]]]:
    tables: list[list[list[str]]] = []
    cur: list[list[str]] = []
    for line in [*text.splitlines(), ""]:
        if line.lstrip().startswith("|"):
            cur.append(_cells(line))
        elif cur:
            tables.append(cur)
            cur = []
    return tables


def _check_table(rows: list[list[str]]) -> None:
    head, sep, *body = rows
    assert all(re.fullmatch(r":?-{3,}:?", c) for c in sep), sep
    assert len(sep) == len(head)
    for r in body:
        assert len(r) == len(head), (head, r)


@pytest.fixture(scope="module")
def fresh_rows() -> list[dict[str, Any]]:
    return run_table3()[1]


def test_table3_markdown_files_parse(tmp_path: Path) -> None:
    assert gcs_main(["offline", "table3", "--out", str(tmp_path), "--no-plots"]) == 0
    (t3,) = _tables((tmp_path / "table3.md").read_text())
    _check_table(t3)
    assert len(t3[0]) == 13 and len(t3) == 2 + 12  # Method, Scenario, 10 entries, ACE
    assert t3[0][:3] == ["Method", "Scenario", "L_x"] and t3[0][-1] == "ACE"
    (cmp,) = _tables((tmp_path / "table3_vs_paper.md").read_text())
    _check_table(cmp)
    assert len(cmp[0]) == 14 and len(cmp) == 2 + 24


def test_readme_tables_parse() -> None:
    for t in _tables((ROOT / "README.md").read_text()):
        _check_table(t)


def _numbers(block: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+\.\d+", block)]


def _skeleton(block: str) -> str:
    return re.sub(r"-?\d+\.\d+", "#", block)


def test_readme_table3_block_is_a_fresh_run(fresh_rows: list[dict[str, Any]]) -> None:
    """Fails on drift. Layout must match exactly; each number within half a unit of its last printed
    digit of the fresh value (so floating-point noise at a rounding boundary does not flip it)."""
    text = (ROOT / "README.md").read_text()
    have = readme.extract_block(text)
    want = readme.render_block(fresh_rows)
    assert _skeleton(have) == _skeleton(want), "README's Table 3 layout drifted: run " + readme.WRITE_HINT
    exact = readme.exact_values(fresh_rows)
    got = _numbers(have)
    assert len(got) == len(exact)
    bad = [(g, e) for g, e in zip(got, exact, strict=True) if abs(g - e) > 0.005 + 1e-9 * abs(e)]
    assert not bad, f"README's Table 3 drifted from a fresh run (printed, fresh): {bad[:5]}; run " + (
        readme.WRITE_HINT
    )


def test_readme_check_and_write(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", copy)
    text = copy.read_text()
    block = readme.extract_block(text)
    drifted = block.replace("**", "", 2)  # one ACE cell loses its bold: a layout drift
    drifted = re.sub(r"\| 0\.05 \|", "| 0.07 |", drifted, count=1)
    assert drifted != block
    copy.write_text(text.replace(block, drifted))
    assert readme.main(["--check", "--readme", str(copy)]) == 1
    assert "differs" in capsys.readouterr().err
    assert readme.main(["--write", "--readme", str(copy)]) == 0
    assert readme.extract_block(copy.read_text()) == block
    assert copy.read_text() == text  # only the block changed, and back to what it was
    assert readme.main(["--check", "--readme", str(copy)]) == 0


def test_readme_without_markers_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "README.md"
    p.write_text("# no markers\n")
    assert readme.main(["--check", "--readme", str(p)]) == 2
    assert "table3:begin" in capsys.readouterr().err
