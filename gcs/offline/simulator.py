"""The paper's closed loop (section IV), vectorized over scenarios and vehicles.

Vehicles: the leader (node 0) and N followers of plant (38). Per run:

* leader: exosystem ``v' = A1 v``, ``v(0) = [R, 0]`` so ``r = C X v = R [cos wt, sin wt]``; it starts
  on its reference ``x0(0) = X v(0)`` and flies ``u0 = K (xhat0 - X v) + U v`` with
  ``(X, U) = leader_reference(plant, omega)``;
* followers: start at ``X v(0) + h_i + initial_error``; the consensus law (20) over the graph of
  the moment (``gcs.control.law``), the distributed observer of ``v`` (``gcs.control.observers``),
  a Luenberger observer per vehicle fed the applied (default) or commanded input (``sim.observer_input``);
* actuators: ``(1 - mu(t)) sat(u)`` through ``protocol.faults.apply_actuator`` on the faulted
  vehicles; a failed vehicle (mu = 1) therefore produces zero thrust and sideslip; a follower
  without links (zero row of H) gets its own feedforward ``q`` only.

Integration: fixed step ``dt``, exact zero-order hold of every linear part with the inputs (and
the measurements fed to the observers) held over the step. All runs of a batch advance together
in one loop over time on ``(runs, vehicles, states)`` arrays; the schedules are evaluated once,
before the loop, into per-step index arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import ace as ace_mod
from gcs.control.law import ConsensusLaw, formation_compensation, leader_input
from gcs.control.observers import DiscreteDistributedObserver, DiscreteObserver, graph_decay, zoh
from gcs.scenario.config import ScenarioConfig
from gcs.scenario.runs import RunSetup, follower_graph, prepare_runs
from protocol.faults import Saturation, apply_actuator

F64 = NDArray[np.float64]
Progress = Callable[[str], None]

#: A run has diverged once any state (true, estimated, or the distributed observer's) leaves
#: ``|.| < DIVERGENCE_LIMIT`` (m, m/s, rad; non-finite included): a thousand kilometres from a 200 m
#: circle, nothing the run computes from then on means anything. Its histories from that step on are
#: NaN, its row's numbers ``None`` and ``diverged_at_s`` the time [s] (checked every 10 steps).
DIVERGENCE_LIMIT = 1e6
_DIVERGENCE_EVERY = 10  # steps between checks (a check costs ~8 us, a step of 12 runs ~70 us)


# --------------------------------------------------------------------------------------------
# runs and batches
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BatchResult:
    """Time histories of a batch: ``S`` runs, ``V = N + 1`` vehicles (leader first)."""

    runs: tuple[RunSetup, ...]
    t: F64  # (T+1,)
    x: F64  # (T+1, S, V, 4) true states
    xhat: F64  # (T+1, S, V, 4) Luenberger estimates
    err: F64  # (T+1, S, V, 2) x/z formation errors (leader: tracking error)
    u_cmd: F64  # (T, S, V, 2)
    u_app: F64  # (T, S, V, 2)
    ref: F64  # (T+1, S, 2) leader reference r(t)
    sat_lo: F64  # (S, 2)
    sat_hi: F64  # (S, 2)
    sat_on: NDArray[np.bool_]  # (T, S, V)
    diverged_at_s: F64  # (S,) first time a state left |.| < DIVERGENCE_LIMIT [s]; NaN: never

    def entries(self, i: int) -> F64:
        cfg = self.runs[i].scenario
        return ace_mod.l2_entries(self.t, self.err[:, i], tuple(cfg.sim.window_s), cfg.sim.l2)  # type: ignore[arg-type]

    def row(self, i: int) -> dict[str, Any]:
        run = self.runs[i]
        e = self.entries(i)
        names = ["L"] + [f"F{k}" for k in range(1, e.shape[0])]
        entries = {}
        for v, nm in enumerate(names):
            entries[f"{nm}_x"] = _finite(e[v, 0])
            entries[f"{nm}_z"] = _finite(e[v, 1])
        final = np.linalg.norm(self.err[-1, i], axis=-1)
        return {
            "method": run.method.value,
            "scenario": run.scenario.name,
            "entries": entries,
            "ace": _finite(ace_mod.ace_value(e)),
            "diverged_at_s": _finite(self.diverged_at_s[i]),
            "final_error_m": {nm: _finite(final[v]) for v, nm in enumerate(names)},
            "l2": run.scenario.sim.l2,
            "window_s": list(run.scenario.sim.window_s),
            "K": np.round(run.K, 6).tolist(),
            "design": run.info,
        }

    def rows(self) -> list[dict[str, Any]]:
        return [self.row(i) for i in range(len(self.runs))]


def _finite(x: Any) -> float | None:
    """A result number, or ``None`` where the run diverged (JSON has no NaN)."""
    f = float(x)
    return f if math.isfinite(f) else None


def _batch_key(r: RunSetup) -> tuple[Any, ...]:
    s = r.scenario
    return (s.sim.dt_s, s.sim.duration_s, s.formation.n_followers)


@dataclass(frozen=True, eq=False)
class _Batch:
    """A batch's constants (``S`` runs, ``V = N + 1`` vehicles, ``T`` steps): the shared control
    objects stacked over the runs, and the schedules evaluated into per-step tables."""

    dt: float
    steps: int
    a_d: F64  # plant ZOH (4, 4), (4, 2)
    b_d: F64
    c: F64  # plant output matrix (2, 4)
    law: ConsensusLaw  # K[S, m, n] and the (mid-step) feedforward U[S, m, q] of every run
    x_ref: F64  # (S, 4, 2) leader reference X
    observer: DiscreteObserver  # one Luenberger gain per run
    dobs: DiscreteDistributedObserver  # a table of every graph any run visits
    h: F64  # (S, N, 4) formation vectors
    q1: F64  # (S, N, 2) formation compensation
    graphs: F64  # (G, N, N) H of every graph of the table
    gidx: NDArray[np.intp]  # (T, S) graph of each run at each step
    mu: F64  # (T, S, V, 2) fault levels
    sat_on: NDArray[np.bool_]  # (T, S, V)
    sat_lo: F64  # (S, 2)
    sat_hi: F64
    use_applied: NDArray[np.bool_]  # (S, 1, 1): observers fed the applied / clipped input
    use_clipped: NDArray[np.bool_]


def _batch(runs: Sequence[RunSetup], plant: Any, dt: float, steps: int, n: int) -> _Batch:
    a, b, c = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C))
    ad, bd = zoh(a, b, dt)
    # feedforward at mid-step (U e^{A1 dt/2} v) or at the sample (U v), folded into the law's U
    ff = [(np.asarray(scipy_expm(r.A1 * dt / 2)) if r.scenario.sim.feedforward_midpoint else np.eye(2)).T
          @ r.U.T for r in runs]
    law = ConsensusLaw.stack([ConsensusLaw.build(plant, r.K, f.T) for r, f in zip(runs, ff, strict=True)])
    graphs: list[F64] = []
    decays: list[F64] = []
    steps_t: F64 = np.arange(steps, dtype=np.float64) * dt
    gidx = np.zeros((steps, len(runs)), dtype=np.intp)
    mu = np.zeros((steps, len(runs), n + 1, 2))
    sat_on = np.zeros(mu.shape[:3], dtype=bool)
    for s, r in enumerate(runs):
        sch = r.schedule
        bps = np.asarray(sch.graph_breakpoints(), dtype=float)
        base = len(graphs)
        for ts in [0.0, *bps.tolist()]:
            hm = follower_graph(sch.topology_at(ts))
            graphs.append(hm)
            decays.append(graph_decay(hm, r.scenario.control.do_gain, dt))
        gidx[:, s] = base + np.searchsorted(bps, steps_t + 1e-9 * dt, side="right")
        mu[:, s] = sch.mu_series(steps_t)
        for ev in sch.saturations:
            sat_on[:, s, ev.vehicle] = (steps_t >= ev.start_s - 1e-9 * dt) & (steps_t < ev.end_s - 1e-9 * dt)
    observer = DiscreteObserver.stack([DiscreteObserver.from_plant(plant, r.L, dt) for r in runs])
    ea = np.stack([scipy_expm(r.A1 * dt) for r in runs])
    dobs = DiscreteDistributedObserver.table(np.stack(decays), ea, dt)
    return _Batch(
        dt, steps, ad, bd, c, law, np.stack([r.X for r in runs]), observer, dobs,
        np.stack([r.h for r in runs]),
        np.stack([formation_compensation(a, np.linalg.pinv(b), r.h) for r in runs]),
        np.stack(graphs), gidx, mu, sat_on,
        np.stack([r.scenario.faults.saturation_lo for r in runs]).astype(float),
        np.stack([r.scenario.faults.saturation_hi for r in runs]).astype(float),
        np.array([r.scenario.sim.observer_input == "applied" for r in runs])[:, None, None],
        np.array([r.scenario.sim.observer_input == "clipped" for r in runs])[:, None, None],
    )


def _initial_state(runs: Sequence[RunSetup], x_ref: F64, n: int) -> tuple[F64, F64, F64, F64]:
    """``(x, xhat, v, vhat)``: the leader on its reference, followers at their slots plus the
    scenario's initial errors, the observers off by theirs."""
    s_n = len(runs)
    v = np.stack([np.array([r.scenario.control.radius_m, 0.0]) for r in runs])  # (S, 2)
    x = np.zeros((s_n, n + 1, 4))
    x[:, 0] = np.einsum("sij,sj->si", x_ref, v)
    for s, r in enumerate(runs):
        x[s, 1:] = x[s, 0] + r.h + np.asarray(r.scenario.formation.initial_error)
    xh = x + np.stack([np.asarray(r.scenario.formation.observer_error) for r in runs])[:, None, :]
    vh = v[:, None, :] + np.stack([np.asarray(r.scenario.formation.do_error) for r in runs])[:, None, :]
    return x, xh, v, np.broadcast_to(vh, (s_n, n, 2)).copy()


def _actuate(b: _Batch, k: int, ucmd: F64, sat: Saturation | None) -> tuple[F64, F64]:
    """``(u applied, u the observers see)`` at step ``k``: ``(1 - mu) sat(u)`` on faulted vehicles."""
    mu_k = b.mu[k]
    if not b.sat_on[k].any():
        uapp = apply_actuator(ucmd, mu_k)
        return uapp, np.where(b.use_applied, uapp, ucmd)
    lo, hi = b.sat_lo[:, None, :], b.sat_hi[:, None, :]
    clipped = apply_actuator(ucmd, mu_k, sat) if sat is not None else (1.0 - mu_k) * np.clip(ucmd, lo, hi)
    uapp = np.where(b.sat_on[k][..., None], clipped, apply_actuator(ucmd, mu_k))
    # anti-windup view: the command limited to the known range, the unknown fault left out
    ulim = np.where(b.sat_on[k][..., None], np.clip(ucmd, lo, hi), ucmd)
    return uapp, np.where(b.use_applied, uapp, np.where(b.use_clipped, ulim, ucmd))


@np.errstate(over="ignore", invalid="ignore")  # an unstable gain overflows: detected, not warned about
def simulate(runs: Sequence[RunSetup], record_every: int = 1) -> BatchResult:
    """Simulate runs that share ``dt``, duration and N in one vectorized loop; a run whose states
    leave ``|.| < DIVERGENCE_LIMIT`` is marked diverged (``BatchResult.diverged_at_s``). Every step
    calls the live loop's objects (the leader's law, :class:`ConsensusLaw`, the Luenberger and the
    distributed observers), stacked over the runs."""
    from gcs.control import model

    if not runs:
        raise ValueError("no runs to simulate")
    keys = {_batch_key(r) for r in runs}
    if len(keys) != 1:
        raise ValueError(f"runs of one batch must share dt, duration and N; got {sorted(keys)}")
    dt, duration, n = next(iter(keys))
    steps = round(duration / dt)
    b = _batch(runs, model.paper_plant(), dt, steps, n)
    x, xh, v, vh = _initial_state(runs, b.x_ref, n)
    s_n, n_rec = len(runs), steps // record_every + 1
    x_hist, xh_hist = np.empty((n_rec, s_n, n + 1, 4)), np.empty((n_rec, s_n, n + 1, 4))
    ref_hist = np.empty((n_rec, s_n, 2))
    u_cmd_hist, u_app_hist = np.empty((steps, s_n, n + 1, 2)), np.empty((steps, s_n, n + 1, 2))
    ad_t, bd_t, c_t = b.a_d.T, b.b_d.T, b.c.T
    ucmd = np.empty((s_n, n + 1, 2))
    same = bool(np.all(b.sat_lo == b.sat_lo[0]) and np.all(b.sat_hi == b.sat_hi[0]))
    sat = Saturation(tuple(b.sat_lo[0]), tuple(b.sat_hi[0])) if same else None
    diverged = np.full(s_n, -1, dtype=np.intp)  # first step with a state out of range, per run
    rec = 0
    for k in range(steps):
        if k % record_every == 0:
            x_hist[rec], xh_hist[rec], ref_hist[rec] = x, xh, v
            rec += 1
        y = x @ c_t
        ucmd[:, 0] = leader_input(b.law.K, b.x_ref, b.law.U, xh[:, 0], v)
        ucmd[:, 1:] = b.law(b.graphs[b.gidx[k]], xh[:, 1:], xh[:, 0], b.h, vh, q1=b.q1)
        uapp, uobs = _actuate(b, k, ucmd, sat)
        u_cmd_hist[k], u_app_hist[k] = ucmd, uapp
        x_new = x @ ad_t + uapp @ bd_t  # the plant: exact ZOH step
        xh = b.observer.step(xh, uobs, y)
        vh, v = b.dobs.step(vh, v, b.gidx[k])
        x = x_new
        if k % _DIVERGENCE_EVERY == 0 and not (
            np.abs(x).max() < DIVERGENCE_LIMIT and np.abs(xh).max() < DIVERGENCE_LIMIT
        ):
            lim = DIVERGENCE_LIMIT
            bad = ~((np.abs(x) < lim).all(axis=(1, 2)) & (np.abs(xh) < lim).all(axis=(1, 2)))
            diverged[bad & (diverged < 0)] = k + 1
            x[bad] = 0.0  # keeps the batch's arithmetic finite; the run's history is masked below
            xh[bad] = 0.0
    if steps % record_every == 0:
        x_hist[rec], xh_hist[rec], ref_hist[rec] = x, xh, v
    for run_i in np.flatnonzero(diverged >= 0):
        gone = np.arange(n_rec) * record_every >= diverged[run_i]
        x_hist[gone, run_i], xh_hist[gone, run_i] = np.nan, np.nan
        u_cmd_hist[diverged[run_i] :, run_i], u_app_hist[diverged[run_i] :, run_i] = np.nan, np.nan
    y_hist = x_hist @ c_t
    err = np.empty((n_rec, s_n, n + 1, 2))
    err[:, :, 0] = y_hist[:, :, 0] - ref_hist
    err[:, :, 1:] = y_hist[:, :, 1:] - y_hist[:, :, :1] - (b.h @ c_t)[None]
    return BatchResult(
        tuple(runs), (np.arange(steps + 1) * dt)[::record_every], x_hist, xh_hist, err, u_cmd_hist,
        u_app_hist, ref_hist, b.sat_lo, b.sat_hi, b.sat_on, np.where(diverged >= 0, diverged * dt, np.nan),
    )


def scipy_expm(m: F64) -> F64:
    import scipy.linalg

    return np.asarray(scipy.linalg.expm(m))


def run_scenarios(scenarios: Sequence[ScenarioConfig], progress: Progress | None = None) -> list[BatchResult]:
    """Prepare every (scenario, method) run and simulate them in as few batches as possible."""
    return simulate_runs(prepare_runs(scenarios), progress)


def simulate_runs(setups: Sequence[RunSetup], progress: Progress | None = None) -> list[BatchResult]:
    """Simulate prepared runs in as few batches as possible (runs sharing dt, duration and N)."""
    groups: dict[tuple[Any, ...], list[RunSetup]] = {}
    for r in setups:
        groups.setdefault(_batch_key(r), []).append(r)
    out = []
    for i, (key, grp) in enumerate(groups.items(), 1):
        if progress:
            progress(f"batch {i}/{len(groups)}: {len(grp)} runs, dt={key[0]} s, {key[1]} s, N={key[2]}")
        out.append(simulate(grp))
    return out


def rows_of(batches: Sequence[BatchResult]) -> list[dict[str, Any]]:
    return [row for b in batches for row in b.rows()]
