"""PNG figures of the offline runs (matplotlib, Agg backend: no display needed).

* :func:`plot_run` - Figs. 8-11 style: (a) trajectories in the (x, z) plane, (b) x and z errors;
* :func:`plot_inputs` - Fig. 12 style: one follower's commanded/applied inputs with the bounds;
* :func:`plot_event_run` - Figs. 13/14 style: trajectories plus error norms with event markers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gcs.offline.simulator import BatchResult
from protocol.faults import FaultKind

_STRIDE_S = 0.05  # plotted sample spacing


def _stride(b: BatchResult) -> int:
    dt = float(b.t[1] - b.t[0]) if b.t.size > 1 else 1.0
    return max(1, round(_STRIDE_S / dt))


def _names(v_n: int) -> list[str]:
    return ["Leader"] + [f"Follower {i}" for i in range(1, v_n)]


def _events(b: BatchResult, i: int) -> list[tuple[float, str]]:
    sch = b.runs[i].schedule
    ev = [(s.time_s, f"switch to {s.topology.name}") for s in sch.switches]
    ev += [(e.time_s, f"F{e.vehicle} loses links") for e in sch.link_losses]
    ev += [(e.time_s, f"F{e.vehicle} cut") for e in sch.cuts]
    ev += [(f.time_s, f"fault on {'L' if f.vehicle == 0 else 'F' + str(f.vehicle)}") for f in sch.faults]
    ev += [(s.start_s, f"saturation on F{s.vehicle}") for s in sch.saturations]
    return sorted(set(ev))


def plot_run(b: BatchResult, i: int, path: Path, title: str | None = None) -> Path:
    run = b.runs[i]
    k = _stride(b)
    t = b.t[::k]
    x = b.x[::k, i]
    err = b.err[::k, i]
    names = _names(x.shape[1])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    for v in range(x.shape[1]):
        ax.plot(x[:, v, 0], x[:, v, 1], lw=1.0, label=names[v])
    ax.plot(b.ref[::k, i, 0], b.ref[::k, i, 1], "k:", lw=0.8, label="reference")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("(a) trajectories")
    ax.legend(fontsize=7, loc="best")
    for j, axis in enumerate(("x", "z")):
        ax = axes[1 + j]
        for v in range(err.shape[1]):
            ax.plot(t, err[:, v, j], lw=1.0, label=names[v])
        for te, _ in _events(b, i):
            ax.axvline(te, color="grey", ls="--", lw=0.7)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{axis} error [m]")
        ax.set_title(f"({'bc'[j]}) {axis} errors")
        ax.grid(alpha=0.3)
    fig.suptitle(title or f"{run.method.value}, scenario {run.scenario.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_inputs(b: BatchResult, i: int, vehicle: int, path: Path, title: str | None = None) -> Path:
    run = b.runs[i]
    k = _stride(b)
    t = b.t[:-1][::k]
    uc = b.u_cmd[::k, i, vehicle]
    ua = b.u_app[::k, i, vehicle]
    labels = (("P [N]", "thrust P"), ("beta_B [rad]", "sideslip beta_B"))
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, uc[:, j], lw=1.0, label="commanded")
        ax.plot(t, ua[:, j], lw=1.0, label="applied")
        ax.axhline(b.sat_hi[i, j], color="r", ls="--", lw=0.8, label="saturation bound")
        ax.axhline(b.sat_lo[i, j], color="r", ls="--", lw=0.8)
        ax.set_ylabel(labels[j][0])
        ax.set_title(labels[j][1])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title or f"Inputs of follower {vehicle}, {run.method.value}, scenario {run.scenario.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_event_run(b: BatchResult, i: int, path: Path, title: str | None = None) -> Path:
    run = b.runs[i]
    k = _stride(b)
    t = b.t[::k]
    x = b.x[::k, i]
    en = np.linalg.norm(b.err[::k, i], axis=-1)
    names = _names(x.shape[1])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    ax = axes[0]
    for v in range(x.shape[1]):
        ax.plot(x[:, v, 0], x[:, v, 1], lw=1.0, label=names[v])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("(a) trajectories")
    ax.legend(fontsize=7)
    ax = axes[1]
    for v in range(en.shape[1]):
        ax.semilogy(t, np.maximum(en[:, v], 1e-4), lw=1.0, label=names[v])
    for te, label in _events(b, i):
        ax.axvline(te, color="grey", ls="--", lw=0.7)
        ax.text(te, ax.get_ylim()[1], label, rotation=90, va="top", ha="right", fontsize=7)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|formation error| [m]")
    ax.set_title("(b) formation error norms")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.suptitle(title or f"{run.method.value}, {run.scenario.description or run.scenario.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s)


def plot_batch(
    b: BatchResult,
    out: Path,
    progress: Callable[[str], None] | None = None,
    methods: Sequence[str] | None = None,
) -> list[Path]:
    """Default figures of the runs in a batch (all, or those of ``methods``): trajectories and errors
    (or error norms with event markers when a link loss, cut or failure happens), and the inputs of a
    saturated follower."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, run in enumerate(b.runs):
        if methods is not None and run.method.value not in methods:
            continue
        stem = f"{_slug(run.scenario.name)}_{run.method.value}"
        sch = run.schedule
        if sch.link_losses or sch.cuts or any(f.fault.kind == FaultKind.FAILURE for f in sch.faults):
            paths.append(plot_event_run(b, i, out / f"{stem}.png"))
        else:
            paths.append(plot_run(b, i, out / f"{stem}.png"))
        if sch.saturations:
            v = sch.saturations[0].vehicle
            paths.append(plot_inputs(b, i, v, out / f"{stem}_inputs_F{v}.png"))
        if progress is not None:
            progress(f"plotted {stem}")
    return paths
