"""Table 3 (and single scenarios): run, tabulate, write md/csv/json.

Row format (``table3.json`` = ``{"rows": [...]}``, ``result.json`` the same for one scenario):
``{"method": "FRFTC" | "FLQR", "scenario": "2&5", "entries": {"L_x", "L_z", "F1_x", ..., "F4_z"},
"ace": float, ...}`` with extra keys (final errors, K, design info) for inspection.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.offline.checks import run_checked
from gcs.offline.paper import paper_row
from gcs.offline.simulator import BatchResult, Progress
from gcs.scenario.config import FIGURE_SCENARIOS, TABLE3_ROWS, ScenarioConfig, shipped_scenario


def json_safe(obj: Any, digits: int = 12) -> Any:
    """``obj`` with every float written to ``digits`` significant digits (``1.1800000000000002`` ->
    ``1.18``: the tail is float noise, not information) and every non-finite float as ``None``
    (JSON has no NaN or Infinity). numpy scalars and arrays become plain numbers and lists."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v, digits) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v, digits) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, str):  # numpy array or scalar
        return json_safe(obj.tolist(), digits)
    if isinstance(obj, bool) or obj is None or isinstance(obj, int | str):
        return obj
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}") if math.isfinite(obj) else None
    return obj


def dumps(obj: Any) -> str:
    """Strict JSON (``allow_nan=False``) of :func:`json_safe` ``(obj)``, indented."""
    return json.dumps(json_safe(obj), indent=2, allow_nan=False)


def table3_scenarios() -> list[ScenarioConfig]:
    """The six Table 3 rows, from the shipped scenario files, in the paper's order."""
    return [shipped_scenario(stem) for stem in TABLE3_ROWS]


def figure_scenarios() -> list[ScenarioConfig]:
    return [shipped_scenario(stem) for stem in FIGURE_SCENARIOS]


def run_table3(progress: Progress | None = None) -> tuple[list[BatchResult], list[dict[str, Any]]]:
    """All 12 runs (6 rows x FRFTC/FLQR) in one vectorized batch; rows sorted FLQR first like the paper."""
    batches, rows = run_checked(table3_scenarios(), progress)
    order = {name: i for i, name in enumerate(s.name for s in table3_scenarios())}
    rows.sort(key=lambda r: (r["method"] != "FLQR", order.get(r["scenario"], 99)))
    return batches, rows


def entry_names(rows: Sequence[dict[str, Any]]) -> list[str]:
    return list(rows[0]["entries"].keys()) if rows else []


def _num(x: float | None) -> str:
    """A table cell: two decimals, or ``diverged`` where the run's number is undefined (None)."""
    return "diverged" if x is None else f"{x:.2f}"


def to_markdown(rows: Sequence[dict[str, Any]], title: str = "Table 3") -> str:
    """Table 3 as Markdown. Column ``F1_x`` is the squared L2 norm of F1's x error (said in the
    caption: a ``|`` in a header cell would split it into two cells)."""
    names = entry_names(rows)
    unit = "m^2 s" if rows and rows[0].get("l2") == "integral" else "m^2"
    head = ["Method", "Scenario", *names, "ACE"]
    lines = [
        f"# {title}",
        "",
        f"Each entry `L_x` ... `F4_z` is the squared L2 norm of that UAV's x or z formation error over "
        f"t in {rows[0]['window_s'] if rows else '?'} s ({unit}); ACE = mean of the entries.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] * len(head)) + "|",
    ]
    for r in rows:
        cells = [r["method"], r["scenario"], *(_num(r["entries"][n]) for n in names), _num(r["ace"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_comparison_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """Each row next to the paper's printed one (paper first, then this project's run)."""
    unit = "m^2 s" if rows and rows[0].get("l2") == "integral" else "m^2"
    return (
        "# Table 3: the paper's rows next to this project's\n\n"
        f"Paper: m^2 as printed. This project: {unit}, window {rows[0]['window_s'] if rows else '?'} s.\n\n"
        + comparison_table(rows)
    )


def comparison_table(rows: Sequence[dict[str, Any]]) -> str:
    """The Markdown table of :func:`to_comparison_markdown` alone (README.md embeds it)."""
    names = entry_names(rows)
    head = ["Method", "Scenario", "source", *names, "ACE"]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] * len(head)) + "|",
    ]
    for r in rows:
        paper = paper_row(r["method"], r["scenario"])
        if paper is not None:
            cells = [r["method"], r["scenario"], "paper", *(f"{paper[n]:.2f}" for n in names)]
            lines.append("| " + " | ".join([*cells, f"{paper['ACE']:.2f}"]) + " |")
        ours = [r["method"], r["scenario"], "ours", *(_num(r["entries"][n]) for n in names)]
        lines.append("| " + " | ".join([*ours, f"**{_num(r['ace'])}**"]) + " |")
    return "\n".join(lines) + "\n"


def write_rows(out: Path, rows: Sequence[dict[str, Any]], stem: str = "table3") -> list[Path]:
    """Write ``stem.md``, ``stem.csv`` and ``stem.json`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    names = entry_names(rows)
    md = out / f"{stem}.md"
    md.write_text(to_markdown(rows))
    cmp_md = out / f"{stem}_vs_paper.md"
    cmp_md.write_text(to_comparison_markdown(rows))
    cs = out / f"{stem}.csv"
    with cs.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "scenario", *names, "ace"])
        for r in rows:
            nums = [r["entries"][n] for n in names] + [r["ace"]]
            w.writerow([r["method"], r["scenario"], *("" if x is None else repr(x) for x in nums)])
    js = out / f"{stem}.json"
    js.write_text(dumps({"rows": list(rows)}))
    return [md, cmp_md, cs, js]


def write_result(out: Path, rows: Sequence[dict[str, Any]], scenario: ScenarioConfig) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / "result.json"
    p.write_text(dumps({"scenario": scenario.model_dump(mode="json"), "rows": list(rows)}))
    return p
