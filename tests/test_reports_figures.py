"""Figures show their point: Fig. 12's bounds and applied input are visible, events are labelled,
identical curves are said to be identical, the log floor is the data's, Fig. 14 compares cut and no cut."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure

from gcs.cli import main as gcs_main
from gcs.offline import plots
from gcs.offline.simulator import BatchResult, run_scenarios
from gcs.offline.table3 import run_table3
from gcs.scenario.config import FIGURE_SCENARIOS, SCENARIO_DIR, shipped_scenario


def _find(batches: list[BatchResult], method: str, scenario: str) -> tuple[BatchResult, int]:
    for b in batches:
        for i, r in enumerate(b.runs):
            if r.method.value == method and r.scenario.name == scenario:
                return b, i
    raise KeyError((method, scenario))


@pytest.fixture(scope="module")
def table3_batches() -> list[BatchResult]:
    return run_table3()[0]


@pytest.fixture(scope="module")
def figure_batches() -> list[BatchResult]:
    return run_scenarios([shipped_scenario(s) for s in FIGURE_SCENARIOS])


def _texts(fig: Figure) -> str:
    parts = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        parts += [t.get_text() for t in ax.texts] + [ax.get_title()]
        leg = ax.get_legend()
        if leg is not None:
            parts += [t.get_text() for t in leg.get_texts()]
    return "\n".join(parts)


def _legend(ax: Any) -> list[str]:
    leg = ax.get_legend()
    return [] if leg is None else [t.get_text() for t in leg.get_texts()]


@pytest.mark.parametrize("scenario", ["3&6", "2&3&6"])
def test_fig12_shows_bounds_and_applied_input(table3_batches: list[BatchResult], scenario: str) -> None:
    b, i = _find(table3_batches, "FRFTC", scenario)
    fig = plots.inputs_figure(b, i, 1)
    ua, uc = b.u_app[:, i, 1], b.u_cmd[:, i, 1]
    for j, ax in enumerate(fig.axes[:2]):
        lo, hi = ax.get_ylim()
        assert lo <= b.sat_lo[i, j] and hi >= b.sat_hi[i, j]  # bounds in view
        assert lo <= ua[:, j].min() and hi >= ua[:, j].max()  # the applied input in view
        bound_span = b.sat_hi[i, j] - b.sat_lo[i, j]
        assert hi - lo < 4 * max(bound_span, ua[:, j].max() - ua[:, j].min())  # not the command's scale
        labels = _legend(ax)
        assert any("saturation" in s and "20" in s for s in labels), labels
    assert np.abs(uc[:, 1]).max() > 10  # the command does leave the view, and the figure says so
    text = _texts(fig)
    assert "anti-windup" in text and "beyond the view" in text, text
    assert "before 20 s" in text, text  # why the applied thrust passes the bound at t = 0


def test_bounds_are_drawn_from_the_saturation_start(table3_batches: list[BatchResult]) -> None:
    b, i = _find(table3_batches, "FRFTC", "3&6")
    ax = plots.inputs_figure(b, i, 1).axes[0]
    bound = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith("saturation bound")]
    assert bound and min(float(np.min(ln.get_xdata())) for ln in bound) >= 20.0 - 1e-9


def test_event_lines_are_labelled(table3_batches: list[BatchResult]) -> None:
    b, i = _find(table3_batches, "FRFTC", "2&6")
    fig = plots.run_figure(b, i)
    for ax in fig.axes[1:3]:
        labels = _legend(ax)
        assert any("switch to full" in s for s in labels) and any("fault on F1" in s for s in labels), labels


def test_identical_curves_are_said_to_be_identical(figure_batches: list[BatchResult]) -> None:
    b, i = _find(figure_batches, "FRFTC", "fig13")
    fig = plots.event_figure(b, i)
    labels = _legend(fig.axes[1])
    assert any("Followers 1-3" in s and "identical" in s for s in labels), labels


def test_log_axis_has_no_artificial_floor(figure_batches: list[BatchResult]) -> None:
    """The converged errors are shown as they are (the old plot clamped them at 1e-4 m), and the
    leader's residual is explained: the O(dt^2) zero-order-hold residual of the held input."""
    b, i = _find(figure_batches, "FRFTC", "fig13")
    fig = plots.event_figure(b, i)
    ax = fig.axes[1]
    leader = next(ln for ln in ax.get_lines() if str(ln.get_label()).startswith("Leader"))
    y = np.asarray(leader.get_ydata(), dtype=float)
    assert np.nanmedian(y[len(y) // 2 :]) < 5e-5
    assert ax.get_ylim()[0] < np.nanmedian(y[len(y) // 2 :])  # the leader's line is in view
    assert "zero-order hold" in _texts(fig)


def test_fig14_compares_cut_and_no_cut(figure_batches: list[BatchResult]) -> None:
    cut = _find(figure_batches, "FRFTC", "fig14_cut")
    nocut = _find(figure_batches, "FRFTC", "fig14_nocut")
    fig = plots.cut_comparison_figure(cut, nocut)
    titles = [ax.get_title() for ax in fig.axes]
    assert any("no cut" in t for t in titles) and any("cut at 25 s" in t for t in titles), titles
    err_axes = [ax for ax in fig.axes if "error" in ax.get_ylabel()]
    assert len(err_axes) == 2 and err_axes[0].get_ylim() == err_axes[1].get_ylim()  # same scale
    # each panel holds its own run: without the cut F1-F3 end ~370 m off, with it ~0.2 m
    ends = []
    for ax in err_axes:
        f13 = next(ln for ln in ax.get_lines() if str(ln.get_label()).startswith("Followers 1-3"))
        ends.append(float(np.asarray(f13.get_ydata())[-1]))
    assert ends[0] > 100.0 and ends[1] < 1.0, ends


@pytest.fixture(scope="module")
def table3_pngs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("t3")
    assert gcs_main(["offline", "table3", "--out", str(out)]) == 0
    return out


def test_table3_draws_frftc_figures_and_the_fig14_comparison(table3_pngs: Path) -> None:
    names = {p.name for p in table3_pngs.glob("*.png")}
    assert "fig14_FRFTC_cut_vs_nocut.png" in names, names
    assert not any("FLQR" in n for n in names), names  # the paper's Figs. 8-14 are FRFTC's
    assert {"2_3_6_FRFTC_inputs_F1.png", "fig13_FRFTC.png", "2_5_FRFTC.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in table3_pngs.glob("*.png"))


def test_run_draws_every_method_the_scenario_lists(tmp_path: Path) -> None:
    assert gcs_main(["offline", "run", str(SCENARIO_DIR / "row_3_6.toml"), "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.glob("*.png")}
    assert {"3_6_FRFTC.png", "3_6_FLQR.png", "3_6_FRFTC_inputs_F1.png", "3_6_FLQR_inputs_F1.png"} <= names
