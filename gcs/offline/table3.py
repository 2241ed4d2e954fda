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

from gcs.offline.config import FIGURE_SCENARIOS, TABLE3_ROWS, ScenarioConfig, shipped_scenario
from gcs.offline.paper import paper_row
from gcs.offline.simulator import BatchResult, Progress, rows_of, run_scenarios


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
    batches = run_scenarios(table3_scenarios(), progress)
    rows = rows_of(batches)
    order = {name: i for i, name in enumerate(s.name for s in table3_scenarios())}
    rows.sort(key=lambda r: (r["method"] != "FLQR", order.get(r["scenario"], 99)))
    return batches, rows


def entry_names(rows: Sequence[dict[str, Any]]) -> list[str]:
    return list(rows[0]["entries"].keys()) if rows else []


def to_markdown(rows: Sequence[dict[str, Any]], title: str = "Table 3") -> str:
    names = entry_names(rows)
    unit = "m^2 s" if rows and rows[0].get("l2") == "integral" else "m^2"
    head = ["Method", "Scenario", *(f"{n} |.|^2" for n in names), "ACE"]
    lines = [
        f"# {title}",
        "",
        f"Squared L2 norms of the x/z formation errors over t in "
        f"{rows[0]['window_s'] if rows else '?'} s ({unit}); ACE = mean of the entries.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] * len(head)) + "|",
    ]
    for r in rows:
        cells = [r["method"], r["scenario"], *(f"{r['entries'][n]:.2f}" for n in names), f"{r['ace']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_comparison_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """Each row next to the paper's printed one (paper first, then this project's run)."""
    names = entry_names(rows)
    unit = "m^2 s" if rows and rows[0].get("l2") == "integral" else "m^2"
    head = ["Method", "Scenario", "source", *names, "ACE"]
    lines = [
        "# Table 3: the paper's rows next to this project's",
        "",
        f"Paper: m^2 as printed. This project: {unit}, window {rows[0]['window_s'] if rows else '?'} s.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] * len(head)) + "|",
    ]
    for r in rows:
        paper = paper_row(r["method"], r["scenario"])
        if paper is not None:
            cells = [r["method"], r["scenario"], "paper", *(f"{paper[n]:.2f}" for n in names)]
            lines.append("| " + " | ".join([*cells, f"{paper['ACE']:.2f}"]) + " |")
        ours = [r["method"], r["scenario"], "ours", *(f"{r['entries'][n]:.2f}" for n in names)]
        lines.append("| " + " | ".join([*ours, f"**{r['ace']:.2f}**"]) + " |")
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
            w.writerow([r["method"], r["scenario"], *(repr(r["entries"][n]) for n in names), repr(r["ace"])])
    js = out / f"{stem}.json"
    js.write_text(dumps({"rows": list(rows)}))
    return [md, cmp_md, cs, js]


def write_result(out: Path, rows: Sequence[dict[str, Any]], scenario: ScenarioConfig) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / "result.json"
    p.write_text(dumps({"scenario": scenario.model_dump(mode="json"), "rows": list(rows)}))
    return p
