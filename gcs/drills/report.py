"""The drill report: ``report.json``, ``report.md`` (a table) and one PNG per drill (matplotlib Agg).

``report.json``: ``drills`` (per drill: name, passed, error, each expectation with its measured value
and bound, the decisions seen, the actions carried out, timings, load average at start and end, the
cross-checks), ``passed``/``failed`` counts, ``wall_s``, ``load_avg`` at the start and end of the run,
``interrupted``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from gcs.drills.harness import DrillResult
from protocol.messages import SERVICE_EVENT_KINDS

__all__ = ["drill_dict", "write_figure", "write_report"]

_FIG_NAME = "{name}.png"


def drill_dict(r: DrillResult) -> dict[str, Any]:
    rec = r.recording
    return {
        "name": r.name, "description": r.description, "passed": r.passed, "error": r.error,
        "expectations": [v.to_dict() for v in r.verdicts],
        "decisions": [{"t_s": round(d.t_s, 3), "kind": d.kind, "sysid": d.sysid, "reason": d.reason[:300]}
                      for d in rec.decisions],
        "commands": [{"t_s": round(c.t_s, 3), "command": c.label, "ok": c.ok, "error": c.error}
                     for c in rec.commands],
        "actions": r.actions,
        "final_modes": {str(s): h[-1][1] for s, h in rec.modes.items() if h},
        "settle_s": r.settle_s, "timings_s": r.timings, "window_s": list(r.window_s),
        "load_avg": r.load_avg, "crosscheck": r.crosscheck,
        "figure": _FIG_NAME.format(name=r.name), "out_dir": r.out_dir,
    }


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def _fmt(v: Any, unit: str) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f} {unit}".strip()
    if isinstance(v, dict):
        return ", ".join(f"{k}: {x}" for k, x in v.items())
    return f"{v} {unit}".strip() if unit in ("m", "s") else str(v)


def markdown(doc: dict[str, Any]) -> str:
    lines = ["# Drill report", "",
             f"{doc['passed']} passed, {doc['failed']} failed of {len(doc['drills'])} drills; wall time "
             f"{doc['wall_s']:.0f} s; load average {doc['load_avg']['start'][0]:.2f} at the start, "
             f"{doc['load_avg']['end'][0]:.2f} at the end"
             + (" (interrupted)" if doc.get("interrupted") else ""),
             "", "| drill | result | expectation | measured | bound | detail |", "|---|---|---|---|---|---|"]
    for d in doc["drills"]:
        res = "PASS" if d["passed"] else "FAIL"
        if d["error"]:
            lines.append(f"| {d['name']} | {res} | (harness) | - | - | {d['error']} |")
        for v in d["expectations"]:
            mark = {True: "ok", False: "FAILED", None: "undecided"}[v["passed"]]
            lines.append(f"| {d['name']} | {res} | {v['type']} ({mark}) | {_fmt(v['measured'], v['unit'])} | "
                         f"{_fmt(v['bound'], v['unit'])} | {v['detail'].replace('|', '/')} |")
    lines += ["", "Figures: one per drill (`<name>.png`): followers' error against the published slot, "
              "measured on the forwarding port; the drill window shaded, decisions marked.", ""]
    return "\n".join(lines)


def write_figure(r: DrillResult, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = r.recording
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for s, (t, err) in sorted(rec.errors.items()):
        if s == 1 or t.size == 0:
            continue
        ax.plot(t, err, lw=1.0, label=f"follower {s}")
    lo, hi = r.window_s
    ax.axvspan(lo, max(hi, lo + 0.05), color="orange", alpha=0.2, label="drill window")
    for d in rec.decisions:
        if d.kind in SERVICE_EVENT_KINDS:  # life cycle, commands, the bus: not decisions
            continue
        ax.axvline(d.t_s, color="k", lw=0.6, ls="--")
        ax.text(d.t_s, 1.0, f" {d.kind}" + (f" {d.sysid}" if d.sysid else ""), rotation=90, va="top",
                ha="left", fontsize=6, transform=ax.get_xaxis_transform())
    for v in r.verdicts:
        bound = getattr(v, "bound", None)
        if v.type == "error_max" and isinstance(bound, int | float):
            ax.axhline(float(bound), color="r", lw=0.8, ls=":", label=f"bound {bound:g} m")
            break
    ax.set_yscale("symlog", linthresh=10.0)  # metres near the slot and hundreds off it, one axis
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("time from the drill's start, s")
    ax.set_ylabel("formation error (forwarding port vs slot), m")
    ax.set_title(f"{r.name}: {'PASS' if r.passed else 'FAIL'}" + (f" ({r.error[:80]})" if r.error else ""),
                 fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    path = out / _FIG_NAME.format(name=r.name)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_report(results: list[DrillResult], out: Path, *, wall_s: float, load_start: list[float],
                 load_end: list[float], interrupted: bool = False, matrix: str = "",
                 figures: bool = True) -> dict[str, Any]:
    drills = [drill_dict(r) for r in results]
    doc = _clean({
        "schema": "frftc.drills/1", "matrix": matrix,
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "passed": sum(1 for d in drills if d["passed"]),
        "failed": sum(1 for d in drills if not d["passed"]), "wall_s": wall_s,
        "load_avg": {"start": load_start, "end": load_end}, "interrupted": interrupted, "drills": drills,
    })
    (out / "report.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    (out / "report.md").write_text(markdown(doc), encoding="utf-8")
    if figures:
        for r in results:
            write_figure(r, out)
    return doc
