"""PNG figures of the offline runs (matplotlib, Agg backend: no display needed).

Each figure is built by a ``*_figure`` function that returns the :class:`Figure` (tests read its
axes, limits and legends) and written by a ``plot_*`` function:

* :func:`run_figure` - Figs. 8-11 style: (a) trajectories in the (x, z) plane, (b)/(c) x and z errors;
* :func:`inputs_figure` - Fig. 12 style: one follower's commanded/applied inputs with the bounds;
* :func:`event_figure` - Fig. 13 style: trajectories plus error norms (log axis) with event markers;
* :func:`cut_comparison_figure` - Fig. 14: the failed UAV left in the graph and cut out, one figure.

Every event line (topology switch, link loss, cut, fault, saturation) is in the legend with its
time; curves that coincide exactly (symmetric followers) are drawn once and labelled as identical.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from gcs.offline.simulator import DIVERGENCE_LIMIT, BatchResult
from protocol.faults import FaultKind

_STRIDE_S = 0.05  # plotted sample spacing [s]
_EVENT_STYLES = (("0.35", "--"), ("black", ":"), ("tab:brown", "-."), ("tab:olive", "--"))
_NOTE: dict[str, Any] = {"fontsize": 7.5, "ha": "left", "va": "bottom", "wrap": True}
#: the Fig. 14 pair in the shipped figure scenarios: (cut, no cut)
FIG14 = ("fig14_cut", "fig14_nocut")


def _stride(b: BatchResult) -> int:
    dt = float(b.t[1] - b.t[0]) if b.t.size > 1 else 1.0
    return max(1, round(_STRIDE_S / dt))


def _names(v_n: int) -> list[str]:
    return ["Leader"] + [f"Follower {i}" for i in range(1, v_n)]


def _events(b: BatchResult, i: int) -> list[tuple[float, str]]:
    """``(time_s, what)`` of every scheduled event, events at the same time joined."""
    sch = b.runs[i].schedule
    ev = [(s.time_s, f"switch to {s.topology.name}") for s in sch.switches]
    ev += [(e.time_s, f"F{e.vehicle} loses links") for e in sch.link_losses]
    ev += [(e.time_s, f"F{e.vehicle} cut") for e in sch.cuts]
    ev += [(f.time_s, f"fault on {'L' if f.vehicle == 0 else 'F' + str(f.vehicle)}") for f in sch.faults]
    ev += [(s.start_s, f"saturation on F{s.vehicle}") for s in sch.saturations]
    by_time: dict[float, list[str]] = {}
    for t, what in sorted(set(ev)):
        by_time.setdefault(t, []).append(what)
    return [(t, ", ".join(w)) for t, w in sorted(by_time.items())]


def _draw_events(ax: Axes, events: Sequence[tuple[float, str]], b: BatchResult, i: int) -> None:
    for k, (t, what) in enumerate(events):
        color, ls = _EVENT_STYLES[k % len(_EVENT_STYLES)]
        ax.axvline(t, color=color, ls=ls, lw=0.9, label=f"t = {t:g} s: {what}")
    t_div = float(b.diverged_at_s[i])
    if np.isfinite(t_div):  # the curves stop here: say why
        label = f"t = {t_div:.3g} s: diverged (a state > {DIVERGENCE_LIMIT:g})"
        ax.axvline(t_div, color="red", lw=1.2, label=label)


def _span(ids: Sequence[int]) -> str:
    if len(ids) > 2 and list(ids) == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}-{ids[-1]}"
    return ", ".join(str(v) for v in ids)


def curve_groups(series: NDArray[np.float64], rtol: float = 1e-9) -> list[tuple[list[int], str]]:
    """Vehicles whose curves coincide (``series``: ``(T, V, ...)``), as ``(indices, label)``.

    Symmetric followers (same graph position, same initial error) have identical errors; drawn
    one on top of the other only the last would show, so each group is one labelled line."""
    v_n = series.shape[1]
    scale = max(1.0, float(np.nanmax(np.abs(series)))) if np.isfinite(series).any() else 1.0
    groups: list[list[int]] = []
    for v in range(v_n):
        for g in groups:
            a, c = series[:, g[0]], series[:, v]
            if g[0] != 0 and v != 0 and np.allclose(a, c, rtol=0.0, atol=rtol * scale, equal_nan=True):
                g.append(v)
                break
        else:
            groups.append([v])
    out = []
    for g in groups:
        if len(g) == 1:
            out.append((g, _names(v_n)[g[0]]))
        else:
            out.append((g, f"Followers {_span(g)} (identical curves)"))
    return out


def _trajectories(ax: Axes, b: BatchResult, i: int, k: int, title: str = "(a) trajectories") -> None:
    x = b.x[::k, i]
    names = _names(x.shape[1])
    for v in range(x.shape[1]):
        ax.plot(x[:, v, 0], x[:, v, 1], lw=1.0, label=names[v], color=f"C{v}")
    ax.plot(b.ref[::k, i, 0], b.ref[::k, i, 1], "k:", lw=0.8, label="reference")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# --- Figs. 8-11 ---------------------------------------------------------------------------------
def run_figure(b: BatchResult, i: int, title: str | None = None) -> Figure:
    run = b.runs[i]
    k = _stride(b)
    t = b.t[::k]
    err = b.err[::k, i]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.0))
    _trajectories(axes[0], b, i, k)
    events = _events(b, i)
    for j, axis in enumerate(("x", "z")):
        ax = axes[1 + j]
        for g, label in curve_groups(err[..., j : j + 1]):
            ax.plot(t, err[:, g[0], j], lw=1.0, label=label, color=f"C{g[0]}")
        _draw_events(ax, events, b, i)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{axis} error [m]")
        ax.set_title(f"({'bc'[j]}) {axis} errors")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title or f"{run.method.value}, scenario {run.scenario.name}")
    fig.tight_layout()
    return fig


def plot_run(b: BatchResult, i: int, path: Path, title: str | None = None) -> Path:
    return _save(run_figure(b, i, title), path)


# --- Fig. 12 ------------------------------------------------------------------------------------
def _view(bounds: tuple[float, float], applied: NDArray[np.float64]) -> tuple[float, float]:
    """y-limits holding the bounds and the applied input with a margin (not the command)."""
    lo = min(bounds[0], float(np.nanmin(applied)))
    hi = max(bounds[1], float(np.nanmax(applied)))
    pad = 0.12 * (hi - lo)
    return lo - pad, hi + pad


def inputs_figure(b: BatchResult, i: int, vehicle: int, title: str | None = None) -> Figure:
    """The inputs against the bounds. The view is the bounds and the applied input; a command that
    winds up beyond it is clipped by the axes and its extreme given in the note."""
    run = b.runs[i]
    k = _stride(b)
    t = b.t[:-1][::k]
    uc = b.u_cmd[::k, i, vehicle]
    ua = b.u_app[::k, i, vehicle]
    sats = [s for s in run.schedule.saturations if s.vehicle == vehicle]
    s0 = min((s.start_s for s in sats), default=float("nan"))
    s1 = min(max((s.end_s for s in sats), default=float("nan")), float(b.t[-1]))
    faulted = any(f.vehicle == vehicle for f in run.schedule.faults)
    labels = (("P [N]", "thrust P", "N"), ("beta_B [rad]", "sideslip beta_B", "rad"))
    fig, axes = plt.subplots(2, 1, figsize=(9.5, 7.2), sharex=True)
    beyond = []
    for j, ax in enumerate(axes):
        lo_b, hi_b = float(b.sat_lo[i, j]), float(b.sat_hi[i, j])
        view = _view((lo_b, hi_b), ua[:, j])
        ax.plot(t, uc[:, j], lw=1.0, label="commanded u", color="C0")
        applied = "applied (1 - mu) sat(u)" if faulted else "applied sat(u)"
        ax.plot(t, ua[:, j], lw=1.2, label=applied, color="C1")
        if sats:
            bound = f"saturation bound (from {s0:g} s)"
            ax.plot([s0, s1], [hi_b, hi_b], color="r", ls="--", lw=0.9, label=bound)
            ax.plot([s0, s1], [lo_b, lo_b], color="r", ls="--", lw=0.9, label="_nolegend_")
            ax.axvspan(float(b.t[0]), s0, color="0.85", alpha=0.5, lw=0, label=f"unbounded: before {s0:g} s")
            ax.axvline(s0, color="r", lw=1.0, label=f"t = {s0:g} s: saturation starts")
        ax.set_ylim(*view)
        peak = float(np.nanmax(np.abs(b.u_cmd[:, i, vehicle, j])))  # every step, not the plotted stride
        if peak > max(abs(view[0]), abs(view[1])):
            beyond.append(f"|{labels[j][1].split()[-1]}| up to {peak:.4g} {labels[j][2]}")
        ax.set_ylabel(labels[j][0])
        ax.set_title(labels[j][1])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("t [s]")
    note = []
    if sats:
        pre = ua[t < s0, 0]
        first = f" (the initial transient's {float(np.min(pre)):.4g} N is applied)" if pre.size else ""
        note.append(f"The bounds apply from {s0:g} s (faults.saturation_start_s); before {s0:g} s the input "
                    f"is unbounded{first}.")
    if beyond:
        # the circle's feedforward U v alone: |U_j v(t)| peaks at R ||U_j|| (v rotates with norm R)
        need = run.scenario.control.radius_m * np.linalg.norm(run.U, axis=1)
        over = [f"|{n}| up to {need[j]:.3g} {u} (bound {b.sat_hi[i, j]:g})"
                for j, (n, u) in enumerate((("P", "N"), ("beta", "rad"))) if need[j] > b.sat_hi[i, j]]
        why = f"the circle's feedforward alone needs {' and '.join(over)}" if over else "it is saturated"
        note.append(
            f"The command goes beyond the view ({'; '.join(beyond)}): the law is a static feedback with no "
            f"anti-windup; the saturated follower cannot fly the circle ({why}), so its error, and the "
            "command with it, grows. sim.observer_input = 'clipped' does not bound it: "
            "that option only changes what the observer is fed (see README, Fig. 12)."
        )
    fig.suptitle(title or f"Inputs of follower {vehicle}, {run.method.value}, scenario {run.scenario.name}")
    fig.tight_layout(rect=(0, 0.1 if note else 0, 1, 1))
    if note:
        fig.text(0.01, 0.005, "\n".join(note), **_NOTE)
    return fig


def plot_inputs(b: BatchResult, i: int, vehicle: int, path: Path, title: str | None = None) -> Path:
    return _save(inputs_figure(b, i, vehicle, title), path)


# --- Figs. 13 and 14 ----------------------------------------------------------------------------
def _norms(ax: Axes, b: BatchResult, i: int, k: int, title: str = "(b) formation error norms") -> str:
    """Error norms on a log axis, without a floor of their own; returns the note on the leader."""
    t = b.t[::k]
    en = np.linalg.norm(b.err[::k, i], axis=-1)
    for g, label in curve_groups(en):
        y = np.where(en[:, g[0]] > 0, en[:, g[0]], np.nan)  # an exact 0 has no logarithm
        ax.semilogy(t, y, lw=1.0, label=label, color=f"C{g[0]}")
    _draw_events(ax, _events(b, i), b, i)
    settled = en[t >= 1.0]
    positive = settled[settled > 0]
    if positive.size:
        ax.set_ylim(bottom=10 ** np.floor(np.log10(float(np.min(positive)))))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|formation error| [m]")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="best")
    dt = b.runs[i].scenario.sim.dt_s
    lead = float(np.nanmedian(en[t >= 1.0, 0])) if (t >= 1.0).any() else float("nan")
    return (
        f"Leader: tracking error {lead:.2g} m, the zero-order hold's O(dt^2) residual (the input is held "
        f"over dt = {dt:g} s, feedforward at mid-step). The followers' formation errors are relative to the "
        "leader and have no floor: converged, they keep decaying exponentially."
    )


def event_figure(b: BatchResult, i: int, title: str | None = None) -> Figure:
    run = b.runs[i]
    k = _stride(b)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    _trajectories(axes[0], b, i, k)
    note = _norms(axes[1], b, i, k)
    fig.suptitle(title or f"{run.method.value}, {run.scenario.description or run.scenario.name}")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.text(0.01, 0.005, note, **_NOTE)
    return fig


def plot_event_run(b: BatchResult, i: int, path: Path, title: str | None = None) -> Path:
    return _save(event_figure(b, i, title), path)


def cut_comparison_figure(cut: tuple[BatchResult, int], nocut: tuple[BatchResult, int]) -> Figure:
    """Fig. 14 as the paper compares it: (a) the failed UAV stays in the graph, (b) it is cut out."""
    (bc, ic), (bn, inn) = cut, nocut
    cuts = bc.runs[ic].schedule.cuts
    t_cut = f"cut at {cuts[0].time_s:g} s" if cuts else "cut"
    fig, axes = plt.subplots(2, 2, figsize=(12, 9.6))
    _trajectories(axes[0, 0], bn, inn, _stride(bn), "(a) no cut: trajectories")
    note = _norms(axes[0, 1], bn, inn, _stride(bn), "(a) no cut: formation error norms")
    _trajectories(axes[1, 0], bc, ic, _stride(bc), f"(b) {t_cut}: trajectories")
    _norms(axes[1, 1], bc, ic, _stride(bc), f"(b) {t_cut}: formation error norms")
    lo = min(axes[0, 1].get_ylim()[0], axes[1, 1].get_ylim()[0])
    hi = max(axes[0, 1].get_ylim()[1], axes[1, 1].get_ylim()[1])
    for ax in (axes[0, 1], axes[1, 1]):
        ax.set_ylim(lo, hi)
    sch = bc.runs[ic].schedule
    failed = ", ".join(f"UAV {f.vehicle} fails at {f.time_s:g} s" for f in sch.faults) or "failure"
    fig.suptitle(f"{bc.runs[ic].method.value}, Fig. 14: {failed}; (a) it stays in the graph, (b) {t_cut}")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.text(0.01, 0.005, note, **_NOTE)
    return fig


# --- batches ------------------------------------------------------------------------------------
def _slug(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s)


def plot_batch(
    b: BatchResult,
    out: Path,
    progress: Callable[[str], None] | None = None,
    methods: Sequence[str] | None = None,
    skip: Sequence[str] = (),
) -> list[Path]:
    """Default figures of the runs in a batch (all, or those of ``methods``; scenarios named in
    ``skip`` are left out): trajectories and errors (or error norms with event markers when a link
    loss, cut or failure happens), and the inputs of a saturated follower."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, run in enumerate(b.runs):
        if (methods is not None and run.method.value not in methods) or run.scenario.name in skip:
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


def _find(batches: Sequence[BatchResult], scenario: str, method: str) -> tuple[BatchResult, int] | None:
    for b in batches:
        for i, r in enumerate(b.runs):
            if r.scenario.name == scenario and r.method.value == method:
                return b, i
    return None


def plot_table3_figures(
    table_batches: Sequence[BatchResult],
    figure_batches: Sequence[BatchResult],
    out: Path,
    progress: Callable[[str], None] | None = None,
    method: str = "FRFTC",
) -> list[Path]:
    """The paper's figures, which show the proposed method only: Figs. 8-12 of the Table 3 rows,
    Fig. 13, and Fig. 14 as one figure comparing the cut with the no-cut run."""
    paths: list[Path] = []
    for b in table_batches:
        paths += plot_batch(b, out, progress, methods=(method,))
    cut, nocut = (_find(figure_batches, name, method) for name in FIG14)
    pair = cut is not None and nocut is not None
    for b in figure_batches:
        paths += plot_batch(b, out, progress, methods=(method,), skip=FIG14 if pair else ())
    if cut is not None and nocut is not None:
        p = _save(cut_comparison_figure(cut, nocut), out / f"fig14_{method}_cut_vs_nocut.png")
        paths.append(p)
        if progress is not None:
            progress(f"plotted {p.stem}")
    return paths
