"""Checks of a prepared run before it is simulated: are its gains stabilizing on the graphs it visits?

The consensus law (20) decouples along the eigenvectors of ``H``: each eigenvalue ``lam`` of ``H``
(over the followers still in the graph) gives a mode ``x' = (A + lam B K) x``, and the leader flies
``u0 = K (xhat0 - X v) + U v``, i.e. ``lam = 1``. The estimation errors add the poles of ``A - L C``
(separation). A gain is therefore usable on a scenario only if ``A + lam B K`` is Hurwitz for every
``lam`` the scenario visits and for the leader's 1, and, since the simulation (and the live loop)
holds the input over ``dt``, only if the sampled loop ``e^{A dt} + lam Gamma K`` is Schur stable as
well. A synthesized FRFTC gain is certified on its ``lambda_interval`` (and FLQR's on
``[eps_min, inf)``); an explicit ``K`` from a scenario file is certified on nothing, which is what
this module is for. It only reads arrays: nothing here changes the design.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control.observers import zoh
from gcs.offline.simulator import BatchResult, Progress, simulate_runs
from gcs.scenario.config import ScenarioConfig
from gcs.scenario.runs import RunSetup, active_eigenvalues, prepare_runs

F64 = NDArray[np.float64]

#: A continuous-time pole counts as stable only with ``Re < -HURWITZ_MARGIN`` [1/s]: a pole on the
#: imaginary axis (a pure double integrator, ``K = 0``) does not bring an error back.
HURWITZ_MARGIN = 1e-9


def _fmt_pole(p: complex) -> str:
    if abs(p.imag) <= 1e-12 * max(1.0, abs(p)):
        return f"{p.real:+.4g}"
    return f"{p.real:+.4g}{p.imag:+.4g}j"


@dataclass(frozen=True)
class ModeCheck:
    """One mode ``A + lam B K``: where ``lam`` comes from, its poles [1/s] and the sampled loop's
    spectral radius (input held over ``dt``)."""

    where: str
    lam: float
    poles: tuple[complex, ...]
    sampled_radius: float

    @property
    def worst_pole(self) -> complex:
        return max(self.poles, key=lambda p: p.real)

    @property
    def max_real_pole(self) -> float:
        return float(self.worst_pole.real)

    @property
    def stable(self) -> bool:
        return self.max_real_pole < -HURWITZ_MARGIN and self.sampled_radius < 1.0

    def describe(self) -> str:
        if self.max_real_pole >= -HURWITZ_MARGIN:
            why = f"pole {_fmt_pole(self.worst_pole)} 1/s of A + lam B K"
        else:
            why = f"poles stable, but sampled at dt its spectral radius is {self.sampled_radius:.6g} >= 1"
        return f"lam = {self.lam:.4g} ({self.where}): {why}"

    def to_json(self) -> dict[str, Any]:
        return {
            "where": self.where,
            "lam": self.lam,
            "max_real_pole": self.max_real_pole,
            "sampled_radius": self.sampled_radius,
            "stable": self.stable,
        }


@dataclass(frozen=True)
class StabilityReport:
    """The gains of one run against every mode it visits."""

    scenario: str
    method: str
    k_source: str
    modes: tuple[ModeCheck, ...]
    observer_poles: tuple[complex, ...]  # A - L C [1/s]

    @property
    def observer_stable(self) -> bool:
        return max(p.real for p in self.observer_poles) < -HURWITZ_MARGIN

    @property
    def stable(self) -> bool:
        return self.observer_stable and all(m.stable for m in self.modes)

    @property
    def max_real_pole(self) -> float:
        return max(m.max_real_pole for m in self.modes)

    def failures(self) -> tuple[ModeCheck, ...]:
        return tuple(m for m in self.modes if not m.stable)

    def message(self, limit: int = 3) -> str:
        """One line: which ``lam`` (which eigenvalue of H, or the leader) and which pole fail."""
        bad = self.failures()
        parts = [m.describe() for m in bad[:limit]]
        if len(bad) > limit:
            parts.append(f"and {len(bad) - limit} more of {len(self.modes)} modes")
        if not self.observer_stable:
            worst = max(self.observer_poles, key=lambda p: p.real)
            parts.append(f"observer A - L C has pole {_fmt_pole(worst)} 1/s")
        src = "from the scenario file" if self.k_source == "config" else f"{self.k_source} design"
        return f"{self.method} {self.scenario}: the gain K ({src}) is not stabilizing: " + "; ".join(parts)

    def to_json(self) -> dict[str, Any]:
        return {
            "stable": self.stable,
            "max_real_pole": self.max_real_pole,
            "observer_max_real_pole": float(max(p.real for p in self.observer_poles)),
            "modes": [m.to_json() for m in self.modes],
        }


def mode_checks(
    a: F64, b: F64, k: F64, lambdas: Sequence[tuple[str, float]], dt: float
) -> tuple[ModeCheck, ...]:
    """:class:`ModeCheck` of ``A + lam B K`` for each ``(where, lam)``; ``dt`` [s] for the sampled loop."""
    ad, bd = zoh(a, b, dt)
    out = []
    for where, lam in lambdas:
        poles = tuple(complex(p) for p in np.linalg.eigvals(a + lam * b @ k))
        radius = float(np.max(np.abs(np.linalg.eigvals(ad + lam * bd @ k))))
        out.append(ModeCheck(where, float(lam), poles, radius))
    return tuple(out)


def visited_lambdas(run: RunSetup) -> list[tuple[str, float]]:
    """The leader's ``lam = 1`` and each distinct eigenvalue of H on every topology the run visits."""
    out: list[tuple[str, float]] = [("the leader", 1.0)]
    seen: set[tuple[str, float]] = set()
    for top in run.schedule.topologies_visited(run.scenario.sim.duration_s):
        name = str(getattr(top, "name", "?"))
        eigs = np.sort(active_eigenvalues(top))
        for j, lam in enumerate(eigs, 1):
            key = (name, round(float(lam), 9))
            if key in seen:
                continue
            seen.add(key)
            out.append((f"eigenvalue {j}/{eigs.size} of H on '{name}'", float(lam)))
    return out


def check_run(run: RunSetup) -> StabilityReport:
    """The stability of ``run``'s K (and L) on the spectra the scenario visits."""
    from gcs.control import model

    plant = model.paper_plant()
    a, b, c = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C))
    modes = mode_checks(a, b, run.K, visited_lambdas(run), run.scenario.sim.dt_s)
    obs = tuple(complex(p) for p in np.linalg.eigvals(a - run.L @ c))
    return StabilityReport(
        run.scenario.name, run.method.value, str(run.info.get("K_source", run.method.value)), modes, obs
    )


class UnstableGainError(ValueError):
    """A run's gain is not stabilizing on a mode its scenario visits; the message says which."""


def run_checked(
    scenarios: Sequence[ScenarioConfig], progress: Progress | None = None, allow_unstable: bool = False
) -> tuple[list[BatchResult], list[dict[str, Any]]]:
    """Prepare, check (:func:`check_run`) and simulate; rows carry their ``"stability"`` report.

    Raises :class:`UnstableGainError` before simulating anything when a gain fails its check,
    unless ``allow_unstable`` (then the failure is reported through ``progress`` and the run is
    simulated; if it diverges, its row says ``diverged_at_s``)."""
    setups = prepare_runs(scenarios)
    reports = {run: check_run(run) for run in setups}
    bad = [rep for rep in reports.values() if not rep.stable]
    if bad and not allow_unstable:
        raise UnstableGainError(bad[0].message())
    for rep in bad:
        if progress is not None:
            progress(f"warning: {rep.message()}; simulating it anyway (allow_unstable)")
    batches = simulate_runs(setups, progress)
    rows = []
    for b in batches:
        for i, run in enumerate(b.runs):
            rows.append({**b.row(i), "stability": reports[run].to_json()})
    return batches, rows
