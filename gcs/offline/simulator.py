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
from gcs.control.law import formation_compensation
from gcs.control.observers import DiscreteObserver, graph_decay, zoh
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


@np.errstate(over="ignore", invalid="ignore")  # an unstable gain overflows: detected, not warned about
def simulate(runs: Sequence[RunSetup], record_every: int = 1) -> BatchResult:
    """Simulate runs that share ``dt``, duration and N in one vectorized loop; a run whose states
    leave ``|.| < DIVERGENCE_LIMIT`` is marked diverged (``BatchResult.diverged_at_s``)."""
    from gcs.control import model

    if not runs:
        raise ValueError("no runs to simulate")
    keys = {_batch_key(r) for r in runs}
    if len(keys) != 1:
        raise ValueError(f"runs of one batch must share dt, duration and N; got {sorted(keys)}")
    dt, duration, n = next(iter(keys))
    plant = model.paper_plant()
    a, b, c = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C))
    s_n, v_n = len(runs), n + 1
    steps = round(duration / dt)
    t = np.arange(steps + 1) * dt

    # -- per-run constants ------------------------------------------------------------------
    kt = np.stack([r.K.T for r in runs])  # (S, 4, 2)
    x_ref = np.stack([r.X for r in runs])  # (S, 4, 2)
    ad, bd = zoh(a, b, dt)
    observers = [DiscreteObserver.from_plant(plant, r.L, dt) for r in runs]
    o_ad = np.stack([o.F.T for o in observers])
    o_bd = np.stack([o.G.T for o in observers])
    o_ld = np.stack([o.Ld.T for o in observers])
    ea_t = np.stack([np.asarray(scipy_expm(r.A1 * dt)).T for r in runs])  # (S, 2, 2)
    # feedforward at mid-step (U e^{A1 dt/2} v) or at the sample (U v), folded into one matrix
    ff_t = np.stack(
        [
            (np.asarray(scipy_expm(r.A1 * dt / 2)) if r.scenario.sim.feedforward_midpoint else np.eye(2)).T
            @ r.U.T
            for r in runs
        ]
    )  # (S, 2, 2)
    h_vec = np.stack([r.h for r in runs])  # (S, N, 4)
    q1 = np.stack([formation_compensation(a, np.linalg.pinv(b), r.h) for r in runs])  # (S, N, 2)
    use_applied = np.array([r.scenario.sim.observer_input == "applied" for r in runs])[:, None, None]
    use_clipped = np.array([r.scenario.sim.observer_input == "clipped" for r in runs])[:, None, None]

    # -- schedules -> per-step tables -------------------------------------------------------
    graphs: list[F64] = []
    decays: list[F64] = []
    gidx = np.zeros((steps, s_n), dtype=np.intp)
    mu = np.zeros((steps, s_n, v_n, 2))
    sat_on = np.zeros((steps, s_n, v_n), dtype=bool)
    sat_lo = np.zeros((s_n, 2))
    sat_hi = np.zeros((s_n, 2))
    t_step = t[:steps]
    for s, r in enumerate(runs):
        sch = r.schedule
        bps = np.asarray(sch.graph_breakpoints(), dtype=float)
        seg_times = [0.0, *bps.tolist()]
        base = len(graphs)
        for ts in seg_times:
            hm = follower_graph(sch.topology_at(ts))
            graphs.append(hm)
            decays.append(graph_decay(hm, r.scenario.control.do_gain, dt))
        gidx[:, s] = base + np.searchsorted(bps, t_step + 1e-9 * dt, side="right")
        mu[:, s] = sch.mu_series(t_step)
        lo, hi = r.scenario.faults.saturation_lo, r.scenario.faults.saturation_hi
        sat_lo[s], sat_hi[s] = lo, hi
        for ev in sch.saturations:
            sat_on[:, s, ev.vehicle] = (t_step >= ev.start_s - 1e-9 * dt) & (t_step < ev.end_s - 1e-9 * dt)
    h_table = np.stack(graphs)
    eh_table = np.stack(decays)
    any_sat = bool(sat_on.any())

    # -- initial state ----------------------------------------------------------------------
    v = np.stack([np.array([r.scenario.control.radius_m, 0.0]) for r in runs])  # (S, 2)
    x = np.zeros((s_n, v_n, 4))
    x[:, 0] = np.einsum("sij,sj->si", x_ref, v)
    for s, r in enumerate(runs):
        x[s, 1:] = x[s, 0] + r.h + np.asarray(r.scenario.formation.initial_error)
    xh = x + np.stack([np.asarray(r.scenario.formation.observer_error) for r in runs])[:, None, :]
    vh = v[:, None, :] + np.stack([np.asarray(r.scenario.formation.do_error) for r in runs])[:, None, :]
    vh = np.broadcast_to(vh, (s_n, n, 2)).copy()

    n_rec = steps // record_every + 1
    x_hist = np.empty((n_rec, s_n, v_n, 4))
    xh_hist = np.empty((n_rec, s_n, v_n, 4))
    ref_hist = np.empty((n_rec, s_n, 2))
    u_cmd_hist = np.empty((steps, s_n, v_n, 2))
    u_app_hist = np.empty((steps, s_n, v_n, 2))
    ad_t, bd_t, c_t = ad.T, bd.T, c.T
    k0t = kt
    ucmd = np.empty((s_n, v_n, 2))
    same_bounds = bool(np.all(sat_lo == sat_lo[0]) and np.all(sat_hi == sat_hi[0]))
    sat = Saturation(tuple(sat_lo[0]), tuple(sat_hi[0])) if same_bounds else None

    diverged = np.full(s_n, -1, dtype=np.intp)  # first step with a state out of range, per run
    rec = 0
    for k in range(steps):
        if k % record_every == 0:
            x_hist[rec], xh_hist[rec], ref_hist[rec] = x, xh, v
            rec += 1
        y = x @ c_t
        # leader: u0 = K (xhat0 - X v) + U v
        e0 = xh[:, 0] - np.einsum("sij,sj->si", x_ref, v)
        ucmd[:, 0] = np.einsum("si,sij->sj", e0, k0t) + np.einsum("si,sij->sj", v, ff_t)
        # followers: u = (H (x) K) Phi + q1 + U vhat
        phi = xh[:, 1:] - xh[:, :1] - h_vec
        hk = h_table[gidx[k]]
        ucmd[:, 1:] = hk @ (phi @ kt) + q1 + vh @ ff_t
        mu_k = mu[k]
        if any_sat and sat_on[k].any():
            if sat is not None:
                clipped = apply_actuator(ucmd, mu_k, sat)
            else:
                clipped = (1.0 - mu_k) * np.clip(ucmd, sat_lo[:, None, :], sat_hi[:, None, :])
            uapp = np.where(sat_on[k][..., None], clipped, apply_actuator(ucmd, mu_k))
            # anti-windup view: the command limited to the known range, the unknown fault left out
            ulim = np.where(sat_on[k][..., None], np.clip(ucmd, sat_lo[:, None, :], sat_hi[:, None, :]), ucmd)
            uobs = np.where(use_applied, uapp, np.where(use_clipped, ulim, ucmd))
        else:
            uapp = apply_actuator(ucmd, mu_k)
            uobs = np.where(use_applied, uapp, ucmd)
        u_cmd_hist[k] = ucmd
        u_app_hist[k] = uapp
        # exact ZOH steps
        x_new = x @ ad_t + uapp @ bd_t
        xh = xh @ o_ad + uobs @ o_bd + y @ o_ld
        ev = vh - v[:, None, :]
        v = v @ ea_t[0] if s_n == 1 else np.einsum("si,sij->sj", v, ea_t)
        vh = (eh_table[gidx[k]] @ ev) @ ea_t + v[:, None, :]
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
        x_hist[gone, run_i] = np.nan
        xh_hist[gone, run_i] = np.nan
        u_cmd_hist[diverged[run_i] :, run_i] = np.nan
        u_app_hist[diverged[run_i] :, run_i] = np.nan
    diverged_at_s = np.where(diverged >= 0, diverged * dt, np.nan)

    t_rec = t[::record_every]
    y_hist = x_hist @ c_t
    err = np.empty((n_rec, s_n, v_n, 2))
    err[:, :, 0] = y_hist[:, :, 0] - ref_hist
    err[:, :, 1:] = y_hist[:, :, 1:] - y_hist[:, :, :1] - (h_vec @ c_t)[None]
    return BatchResult(
        tuple(runs), t_rec, x_hist, xh_hist, err, u_cmd_hist, u_app_hist, ref_hist, sat_lo, sat_hi, sat_on,
        diverged_at_s,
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
