"""PNG figures of a live demo run (matplotlib, Agg backend): trajectories, formation errors, ACE.

Every figure marks the security schema's decisions (link lost, rejoin, isolate) and the drills with
vertical lines (time plots) or markers at the vehicles' positions (trajectories).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

__all__ = ["MARKED_KINDS", "write_demo_plots"]

#: Event kinds drawn on the figures, with their line style.
MARKED_KINDS: dict[str, dict[str, Any]] = {
    "drill_started": {"color": "tab:gray", "ls": ":"},
    "link_lost": {"color": "tab:red", "ls": "--"},
    "rejoin": {"color": "tab:green", "ls": "--"},
    "isolate": {"color": "tab:purple", "ls": "-."},
}


def _mark(ax: Any, events: Sequence[dict[str, Any]]) -> None:
    seen: set[str] = set()
    for ev in events:
        style = MARKED_KINDS.get(ev["kind"])
        if style is None:
            continue
        label = None if ev["kind"] in seen else ev["kind"].replace("_", " ")
        seen.add(ev["kind"])
        ax.axvline(ev["t_s"], lw=1.0, label=label, **style)


def write_demo_plots(out: Path, arrays: dict[str, np.ndarray], sysids: Sequence[int],
                     ace_timeline: Sequence[Sequence[float | None]], ace_threshold: float,
                     events: Sequence[dict[str, Any]]) -> list[Path]:
    """``arrays``: the run record (``t`` (T,), ``pos``/``error`` (T, V, 2), NED north/east, m)."""
    t, pos, err = arrays["t"], arrays["pos"], arrays["error"]
    names = ["leader (UAV 0)"] + [f"UAV {i} (sysid {s})" for i, s in enumerate(sysids[1:], start=1)]
    paths = []

    fig, ax = plt.subplots(figsize=(7, 7))
    for v, name in enumerate(names):
        ax.plot(pos[:, v, 1], pos[:, v, 0], lw=1.0, label=name)
    for ev in events:
        style = MARKED_KINDS.get(ev["kind"])
        if style is None or ev.get("sysid") not in sysids or t.size == 0:
            continue
        k = int(np.searchsorted(t, ev["t_s"]).clip(0, t.size - 1))
        v = list(sysids).index(ev["sysid"])
        ax.plot(pos[k, v, 1], pos[k, v, 0], marker="o", color=style["color"], ms=7, ls="none")
        ax.annotate(ev["kind"].replace("_", " "), (pos[k, v, 1], pos[k, v, 0]), fontsize=7,
                    xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Live formation: trajectories (markers: decisions at the vehicle)")
    ax.legend(fontsize=8, loc="upper right")
    paths.append(_save(fig, out / "trajectories.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for v, name in enumerate(names):
        ax.plot(t, np.hypot(err[:, v, 0], err[:, v, 1]), lw=1.0, label=name)
    _mark(ax, events)
    ax.axhline(5.0, color="k", lw=0.6, ls=":", label="5 m")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("formation time (s)")
    ax.set_ylabel("|formation error| (m, linear below 1 m)")
    ax.set_title("Formation errors (leader: from the reference; followers: from leader + h_i)")
    ax.legend(fontsize=7, ncol=2)
    paths.append(_save(fig, out / "errors.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    if ace_timeline:
        rows = np.array([[r[0], r[1], np.nan if r[2] is None else r[2]] for r in ace_timeline], dtype=float)
        ax.plot(rows[:, 0], rows[:, 1], lw=1.0, label="ACE, every vehicle")
        ax.plot(rows[:, 0], rows[:, 2], lw=1.4, label="ACE, vehicles in the graph (the schema's)")
    ax.axhline(ace_threshold, color="tab:orange", lw=1.0, ls="--", label="ace_threshold")
    _mark(ax, events)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("formation time (s)")
    ax.set_ylabel("ACE (m$^2$ s, linear below 1)")
    ax.set_title("Accumulated cooperative error and the security schema's decisions")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "ace.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
