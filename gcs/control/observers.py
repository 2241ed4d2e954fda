"""State observers of the paper's section III (pure numpy/scipy).

Two observers run on the ground station, one of each per vehicle:

* the Luenberger observer (13) of each vehicle's own state from its measured output
  ``y = C x + D u``: ``xhat' = A xhat + B u + L (y - C xhat - D u)``; its error obeys (14),
  ``delta' = (A - L C) delta``;
* the distributed observer of the leader's exosystem state ``v0`` (contribution 1 of the paper)
  over the current follower graph with ``H = L_G + Delta`` (12):

      vhat_i' = A1 vhat_i + c [ sum_j a_ij (vhat_j - vhat_i) + a_i0 (v0 - vhat_i) ]

  i.e. ``vhat' = (I (x) A1) vhat - c (H (x) I)(vhat - 1 (x) v0)``. The error
  ``ev = vhat - 1 (x) v0`` obeys ``ev' = (I (x) A1 - c H (x) I) ev``; both terms commute, so its
  eigenvalues are ``-c lambda_k(H) + eig(A1)``. ``A1`` of the Dubins circle has the imaginary
  eigenvalues ``+-j omega`` and ``H`` is positive definite for a graph in which every follower
  reaches the leader, so any gain ``c > 0`` makes the error decay at the rate ``c lambda_min(H)``.
  A larger ``c`` converges faster; on the line graph of the paper ``lambda_min(H) = 0.12``.
  An isolated follower (all links lost: its row and column of ``H`` are zero) runs its copy
  open-loop, ``vhat_i' = A1 vhat_i``, which keeps a converged estimate exact.

Everything is vectorized over leading axes: states are ``(..., N, n)`` arrays (vehicles on the
second-to-last axis), inputs ``(..., N, m)``, outputs ``(..., N, p)``, graphs ``(..., N, N)``.
Discrete steps are exact zero-order holds for a given ``dt`` (inputs, and the innovation of the
Luenberger observer, held over the step), precomputed once. A batch of runs with a gain each (the
offline simulator) stacks its observers: :meth:`DiscreteObserver.stack`,
:meth:`DiscreteDistributedObserver.table`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from gcs.control.checks import check_matrix, check_square, check_state_space, transposed

F64 = NDArray[np.float64]

#: Default gain of the distributed observer: error decay rate c * lambda_min(H); 0.24 1/s on the
#: paper's line graph (time constant about 4 s), 2 1/s on the full graph.
DEFAULT_DO_GAIN = 2.0


def zoh(a: ArrayLike, b: ArrayLike, dt: float) -> tuple[F64, F64]:
    """Exact zero-order-hold discretization of ``x' = a x + b w``: ``x+ = Ad x + Bd w``."""
    a_ = np.asarray(a, dtype=float)
    b_ = np.asarray(b, dtype=float)
    n, k = a_.shape[0], b_.shape[1]
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    m = np.zeros((n + k, n + k))
    m[:n, :n] = a_
    m[:n, n:] = b_
    e = scipy.linalg.expm(m * dt)
    return e[:n, :n].copy(), e[:n, n:].copy()


def luenberger_rhs(
    a: ArrayLike,
    b: ArrayLike,
    c: ArrayLike,
    gain: ArrayLike,
    xhat: ArrayLike,
    u: ArrayLike,
    y: ArrayLike,
    d: ArrayLike | None = None,
) -> F64:
    """Continuous right-hand side of observer (13) for ``xhat[..., n]``, ``u[..., m]``, ``y[..., p]``."""
    a_, b_, c_, l_ = (np.asarray(m, dtype=float) for m in (a, b, c, gain))
    xh = np.asarray(xhat, dtype=float)
    uu = np.asarray(u, dtype=float)
    yhat = xh @ c_.T
    if d is not None:
        yhat = yhat + uu @ np.asarray(d, dtype=float).T
    return np.asarray(xh @ a_.T + uu @ b_.T + (np.asarray(y, dtype=float) - yhat) @ l_.T)


@dataclass(frozen=True, eq=False)
class DiscreteObserver:
    """Exact ZOH step of the Luenberger observer (13) with ``u`` and the innovation held over ``dt``.

    Between samples the observer integrates ``xhat' = A xhat + B u + L (y_k - C xhat_k - D u_k)``
    with the input and the innovation of the sample held (the measurement is only known at the
    sample): ``xhat+ = Ad xhat + Bd u + Ld (y - C xhat - D u)`` with ``Ad = e^{A dt}``,
    ``[Bd, Ld] = int_0^dt e^{A s} ds [B, L]``. For a plant discretized with the same hold the
    estimation error obeys ``delta+ = (Ad - Ld C) delta`` exactly: no lag bias on a moving target
    (holding ``y`` alone inside ``e^{(A - LC) dt}`` would lag a 31 m/s vehicle by ~dt/2).
    ``from_matrices`` (and ``from_plant``) check the shapes and that ``Ad - Ld C`` is Schur stable (``dt``
    small against ``A - LC``).
    """

    Ad: F64
    Bd: F64
    Ld: F64
    C: F64
    D: F64
    dt: float
    F: F64  # Ad - Ld C: the error / state transition of the observer
    G: F64  # Bd - Ld D

    @staticmethod
    def from_matrices(
        a: ArrayLike, b: ArrayLike, c: ArrayLike, gain: ArrayLike, dt: float, d: ArrayLike | None = None
    ) -> DiscreteObserver:
        a_, b_, c_, d_ = check_state_space(a, b, c, d)
        (n, m), p = b_.shape, c_.shape[0]
        l_ = check_matrix("L", gain, (n, p))
        ad, bw = zoh(a_, np.hstack([b_, l_]), dt)
        bd, ld = bw[:, :m].copy(), bw[:, m:].copy()
        f = ad - ld @ c_
        rho = float(np.max(np.abs(np.linalg.eigvals(f))))
        if rho >= 1.0:
            raise ValueError(
                f"discrete observer unstable for dt = {dt} s (spectral radius of Ad - Ld C = {rho:.4f}); "
                "reduce dt or the observer gain"
            )
        return DiscreteObserver(ad, bd, ld, c_, d_, float(dt), f, bd - ld @ d_)

    @staticmethod
    def from_plant(plant: Any, gain: ArrayLike, dt: float) -> DiscreteObserver:
        """From an object with ``A, B, C, D`` attributes (``gcs.control.model.Plant``)."""
        return DiscreteObserver.from_matrices(plant.A, plant.B, plant.C, gain, dt, plant.D)

    @staticmethod
    def stack(observers: Sequence[DiscreteObserver]) -> DiscreteObserver:
        """One observer for a batch of runs of the same plant and ``dt``, a gain each: its matrices
        are ``(S, ., .)`` stacks and :meth:`step` takes ``xhat[S, N, n]`` (run ``s`` its own gain)."""
        if not observers:
            raise ValueError("no observers to stack")
        first = observers[0]
        if any(o.dt != first.dt or not (np.array_equal(o.C, first.C) and np.array_equal(o.D, first.D))
               for o in observers):
            raise ValueError("stacked observers must share C, D and dt")
        ad, bd, ld, f, g = (np.stack([getattr(o, name) for o in observers])
                            for name in ("Ad", "Bd", "Ld", "F", "G"))
        return DiscreteObserver(ad, bd, ld, first.C, first.D, first.dt, f, g)

    def step(self, xhat: ArrayLike, u: ArrayLike, y: ArrayLike) -> F64:
        """One step for ``xhat[..., n]``, input ``u[..., m]`` and measurement ``y[..., p]``."""
        return np.asarray(
            np.asarray(xhat, float) @ transposed(self.F)
            + np.asarray(u, float) @ transposed(self.G)
            + np.asarray(y, float) @ transposed(self.Ld)
        )

    def error_matrix(self) -> F64:
        """Discrete error dynamics ``delta+ = (Ad - Ld C) delta``."""
        return self.F


def distributed_rhs(a1: ArrayLike, c: float, h: ArrayLike, vhat: ArrayLike, v0: ArrayLike) -> F64:
    """Continuous right-hand side of the distributed observer.

    ``vhat[..., N, q]``, leader state ``v0[..., q]``, graph ``h[..., N, N]`` (H = L + Delta).
    Only the pinning term (the diagonal excess of H over the Laplacian) reads ``v0``:
    ``-c (H (x) I)(vhat - 1 (x) v0) = c [sum_j a_ij (vhat_j - vhat_i) + a_i0 (v0 - vhat_i)]``.
    """
    a1_ = np.asarray(a1, dtype=float)
    vh = np.asarray(vhat, dtype=float)
    ev = vh - np.asarray(v0, dtype=float)[..., None, :]
    return np.asarray(vh @ a1_.T - c * (np.asarray(h, dtype=float) @ ev))


def _check_c(c: float) -> float:
    if not (c > 0 and np.isfinite(c)):
        raise ValueError(f"distributed observer gain c must be > 0, got {c}")
    return float(c)


def graph_decay(h: ArrayLike, c: float, dt: float) -> F64:
    """``expm(-c H dt)`` for symmetric ``H[..., N, N]`` (batched, by eigendecomposition)."""
    h_ = np.asarray(h, dtype=float)
    if not np.allclose(h_, np.swapaxes(h_, -1, -2), atol=1e-12):
        raise ValueError("H must be symmetric (undirected follower graph)")
    w, v = np.linalg.eigh(h_)
    return np.asarray((v * np.exp(-_check_c(c) * dt * w)[..., None, :]) @ np.swapaxes(v, -1, -2))


@dataclass(frozen=True, eq=False)
class DiscreteDistributedObserver:
    """Exact step of the distributed observer over one graph ``H`` (or a batch of graphs).

    Exact when ``v0`` follows the exosystem ``v0' = A1 v0`` over the step (as the leader's
    reference does): ``ev+ = e^{-c H dt} ev e^{A1 dt}^T``. Precompute once per graph and ``dt``
    with :meth:`build`; on a topology switch build a new one (cheap: one eigendecomposition).
    """

    EH: F64  # (..., N, N) = expm(-c H dt)
    EA: F64  # (q, q) = expm(A1 dt); (S, q, q) for a table (one exosystem per run)
    c: float  # NaN for a table (a gain per run, folded into EH)
    dt: float

    @staticmethod
    def build(
        a1: ArrayLike, h: ArrayLike, c: float = DEFAULT_DO_GAIN, dt: float = 0.01
    ) -> DiscreteDistributedObserver:
        a1_ = check_square("A1", a1)
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        return DiscreteDistributedObserver(
            graph_decay(h, c, dt), scipy.linalg.expm(a1_ * dt), float(c), float(dt)
        )

    @staticmethod
    def table(decays: ArrayLike, ea: ArrayLike, dt: float) -> DiscreteDistributedObserver:
        """For a batch of runs whose graphs switch at times of their own: ``decays[G, N, N]`` the
        ``expm(-c H dt)`` of every graph any run visits (:func:`graph_decay`, each with its run's
        gain), ``ea[S, q, q]`` each run's ``expm(A1 dt)``; :meth:`step` picks the graph per run."""
        return DiscreteDistributedObserver(
            np.asarray(decays, float), np.asarray(ea, float), math.nan, float(dt)
        )

    def step(self, vhat: ArrayLike, v0: ArrayLike, graph: Any = None) -> tuple[F64, F64]:
        """Advance ``vhat[..., N, q]`` and the leader's ``v0[..., q]`` by one step; returns both.
        For a :meth:`table`: ``vhat[S, N, q]``, ``v0[S, q]`` and ``graph[S]`` the index of each run's
        graph in the table."""
        v0_ = np.asarray(v0, dtype=float)
        ev = np.asarray(vhat, dtype=float) - v0_[..., None, :]
        if graph is None:
            v0n = v0_ @ self.EA.T
            evn = (self.EH @ ev) @ self.EA.T
        else:
            eat = transposed(self.EA)
            v0n = v0_ @ eat[0] if eat.shape[0] == 1 else np.einsum("si,sij->sj", v0_, eat)
            evn = (self.EH[graph] @ ev) @ eat
        return np.asarray(evn + v0n[..., None, :]), np.asarray(v0n)

