"""The FRFTC consensus law (16)/(17)/(20) and the formation feasibility condition (18).

For followers ``1..N`` with observer states ``xhat_i``, the leader's estimate ``xhat_0`` and
formation vectors ``h_i``:

    Phi_i = xhat_i - xhat_0 - h_i
    u     = (H (x) K) Phi + q1 + q2,        H = L_G + Delta (12)
    q1_i  = -Bhat (A h_i - hdot_i)           (formation compensation, (18))
    q2_i  = U vhat_i                         (leader feedforward from the distributed observer)

Row ``i`` of ``(H (x) K) Phi`` is ``K [sum_j a_ij (Phi_i - Phi_j) + a_i0 Phi_i]``: only pinned
followers (``a_i0 > 0``) use ``xhat_0``; the neighbour part needs no leader information. An
isolated follower (zero row in H) gets ``u_i = q1_i + q2_i``, its own feedforward only.

``Bhat`` is the left inverse of B (``Bhat B = I``, the Moore-Penrose pseudo-inverse for a full
column rank B) and ``Bbar`` an orthonormal basis of the left null space (``Bbar B = 0``); together
they form the non-singular ``B' = [Bhat; Bbar]`` of the paper. (The paper's (20) prints ``Bbar``
in ``q1``; the compensation that satisfies ``B q1 + A h - hdot = 0`` is the ``Bhat`` one.)

Vectorized: ``xhat[..., N, n]``, ``xhat0[..., n]``, ``h[..., N, n]``, ``vhat[..., N, q]``, ``H``
either dense ``[..., N, N]`` or a ``scipy.sparse`` matrix (no batch axis) for large sparse graphs.
A batch of runs with a gain each (the offline simulator) stacks them: :meth:`ConsensusLaw.stack`,
``K[S, m, n]`` in :func:`leader_input`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse
from numpy.typing import ArrayLike, NDArray

from gcs.control.checks import check_matrix, transposed

F64 = NDArray[np.float64]


class FormationError(ValueError):
    """A formation vector that violates the feasibility condition (18)."""


def input_split(b: ArrayLike) -> tuple[F64, F64]:
    """``(Bhat, Bbar)``: left inverse (m x n) and left null-space basis ((n-m) x n) of B (n x m)."""
    b_ = check_matrix("B", b, (None, None))
    if np.linalg.matrix_rank(b_) < b_.shape[1]:
        raise ValueError("B must have full column rank (Assumption 1)")
    bhat = np.linalg.pinv(b_)
    bbar = scipy.linalg.null_space(b_.T).T
    return np.asarray(bhat), np.asarray(bbar)


def formation_residual(a: ArrayLike, b: ArrayLike, h: ArrayLike, hdot: ArrayLike | None = None) -> F64:
    """``Bbar (A h_i - hdot_i)`` per follower: shape ``h.shape[:-1] + (n - m,)``."""
    a_ = np.asarray(a, dtype=float)
    h_ = np.asarray(h, dtype=float)
    hd = np.zeros_like(h_) if hdot is None else np.broadcast_to(np.asarray(hdot, dtype=float), h_.shape)
    _, bbar = input_split(b)
    return np.asarray((h_ @ a_.T - hd) @ bbar.T)


def check_formation(plant: Any, h: ArrayLike, hdot: ArrayLike | None = None, tol: float = 1e-9) -> None:
    """Raise :class:`FormationError` when (18) ``Bbar (A h_i - hdot_i) = 0`` fails for a follower.

    ``h`` is ``(N, n)`` (row ``k`` is follower ``k + 1``); ``hdot`` defaults to zero (a fixed
    formation). The tolerance is relative to ``max(1, |A h_i - hdot_i|)``. A wrong shape raises
    DimensionError.
    """
    n = np.asarray(plant.A).shape[0]
    h_ = check_matrix("h", np.atleast_2d(np.asarray(h, dtype=float)), (None, n))
    hd = np.zeros_like(h_) if hdot is None else check_matrix("hdot", np.atleast_2d(hdot), h_.shape)
    res = formation_residual(plant.A, plant.B, h_, hd)
    drive = np.linalg.norm(h_ @ np.asarray(plant.A, float).T - hd, axis=-1)
    for k in range(h_.shape[0]):
        r = float(np.linalg.norm(res[k]))
        if r > tol * max(1.0, float(drive[k])):
            raise FormationError(
                f"formation vector of follower {k + 1} violates feasibility condition (18): "
                f"|Bbar (A h - hdot)| = {r:.3g} (residual {np.round(res[k], 6).tolist()}); "
                "the input cannot compensate A h - hdot outside the range of B"
            )


def formation_compensation(a: ArrayLike, bhat: ArrayLike, h: ArrayLike, hdot: ArrayLike | None = None) -> F64:
    """``q1_i = -Bhat (A h_i - hdot_i)`` for ``h[..., N, n]``."""
    h_ = np.asarray(h, dtype=float)
    drive = h_ @ np.asarray(a, float).T
    if hdot is not None:
        drive = drive - np.asarray(hdot, dtype=float)
    return np.asarray(-(drive @ np.asarray(bhat, float).T))


def consensus_term(h_graph: Any, k: ArrayLike, phi: ArrayLike) -> F64:
    """``(H (x) K) Phi`` for ``Phi[..., N, n]``: row i is ``K sum_j H_ij Phi_j``.

    Computed as ``H (Phi K^T)`` (N x N times N x m: cheaper than ``(H Phi) K^T``). ``h_graph``
    may be a dense array ``[..., N, N]`` or a scipy sparse matrix (then ``Phi`` is ``(N, n)``).
    """
    pk = np.asarray(phi, dtype=float) @ transposed(k)
    if scipy.sparse.issparse(h_graph):
        return np.asarray(h_graph @ pk)
    return np.asarray(np.asarray(h_graph) @ pk)


def graph_operator(h_graph: ArrayLike, dense_max: int = 256, density_max: float = 0.1) -> Any:
    """H in the faster form for :func:`consensus_term`: CSR when large and sparse, else dense.

    Measured (tests/bench_control.py, line graph): dense H costs ~0.45 ms per tick at N = 1000
    (it reads N^2 entries) against ~30 us for CSR; below a few hundred followers dense is as fast.
    """
    h_ = np.asarray(h_graph, dtype=float)
    n = h_.shape[-1]
    if h_.ndim == 2 and n > dense_max and np.count_nonzero(h_) <= density_max * n * n:
        return scipy.sparse.csr_matrix(h_)
    return h_


@dataclass(frozen=True, eq=False)
class ConsensusLaw:
    """Precomputed law: gain ``K`` (m x n), feedforward ``U`` (m x q), ``A`` and ``Bhat``."""

    K: F64
    U: F64
    A: F64
    Bhat: F64

    @staticmethod
    def build(plant: Any, k: ArrayLike, u_ff: ArrayLike) -> ConsensusLaw:
        a = np.asarray(plant.A, dtype=float)
        b = np.asarray(plant.B, dtype=float)
        m, n = b.shape[1], a.shape[0]
        k_ = check_matrix("K", k, (m, n))
        u_ = check_matrix("U", u_ff, (m, None))
        bhat, _ = input_split(b)
        return ConsensusLaw(k_, u_, a, bhat)

    @staticmethod
    def stack(laws: Sequence[ConsensusLaw]) -> ConsensusLaw:
        """One law for a batch of runs of the same plant: ``K[S, m, n]``, ``U[S, m, q]``; applied to
        ``xhat[S, N, n]`` (run ``s`` with its own gain and feedforward)."""
        if not laws:
            raise ValueError("no laws to stack")
        first = laws[0]
        if any(not (np.array_equal(w.A, first.A) and np.array_equal(w.Bhat, first.Bhat)) for w in laws):
            raise ValueError("stacked laws must share the plant (A, Bhat)")
        return ConsensusLaw(np.stack([w.K for w in laws]), np.stack([w.U for w in laws]), first.A, first.Bhat)

    def feedforward(self, h: ArrayLike, vhat: ArrayLike, hdot: ArrayLike | None = None) -> F64:
        """``q = q1 + q2`` per follower: the input an isolated follower still gets."""
        q1 = formation_compensation(self.A, self.Bhat, h, hdot)
        return np.asarray(q1 + np.asarray(vhat, dtype=float) @ transposed(self.U))

    def __call__(
        self,
        h_graph: Any,
        xhat: ArrayLike,
        xhat0: ArrayLike,
        h: ArrayLike,
        vhat: ArrayLike,
        hdot: ArrayLike | None = None,
        q1: ArrayLike | None = None,
    ) -> F64:
        """Inputs ``u[..., N, m]`` of all followers. ``q1`` may be passed precomputed (fixed h)."""
        phi = (
            np.asarray(xhat, dtype=float)
            - np.asarray(xhat0, dtype=float)[..., None, :]
            - np.asarray(h, float)
        )
        u = consensus_term(h_graph, self.K, phi)
        q1_ = formation_compensation(self.A, self.Bhat, h, hdot) if q1 is None else np.asarray(q1, float)
        return np.asarray(u + q1_ + np.asarray(vhat, dtype=float) @ transposed(self.U))


def leader_input(k: ArrayLike, x_ref: ArrayLike, u_ff: ArrayLike, xhat0: ArrayLike, v: ArrayLike) -> F64:
    """Leader's tracking law ``u0 = K (xhat0 - X v) + U v`` for ``xhat0[..., n]``, ``v[..., q]``;
    a batch of runs passes ``K[S, m, n]``, ``X[S, n, q]``, ``U[S, m, q]``, ``xhat0[S, n]``, ``v[S, q]``."""
    v_ = np.asarray(v, dtype=float)
    if np.ndim(k) == 3:
        err = np.asarray(xhat0, dtype=float) - np.einsum("sij,sj->si", np.asarray(x_ref, float), v_)
        ff = np.einsum("si,sij->sj", v_, transposed(u_ff))
        return np.asarray(np.einsum("si,sij->sj", err, transposed(k)) + ff)
    err = np.asarray(xhat0, dtype=float) - v_ @ np.asarray(x_ref, float).T
    return np.asarray(err @ np.asarray(k, float).T + v_ @ np.asarray(u_ff, float).T)
