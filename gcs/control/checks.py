"""Argument checks shared by every entry point of ``gcs.control`` (python-control style).

One helper for matrices, :func:`check_matrix`, so that every shape error names the argument, says
what shape was expected and what came, and is a :class:`DimensionError` (a ``ValueError``); and
:func:`read_only`, the immutable copy every result type and the plant store. Pure numpy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "DimensionError",
    "check_lambda_interval",
    "check_matrix",
    "check_square",
    "check_state_space",
    "read_only",
    "transposed",
]


class DimensionError(ValueError):
    """A matrix argument has the wrong shape or non-finite entries (the message names the argument,
    the expected shape and the actual one)."""


def _shape_text(shape: tuple[int | None, int | None], actual: tuple[int, ...]) -> str:
    # A free dimension (None) shows the actual size when there is one, so "(4, 2)" reads as expected.
    free = actual if len(actual) == 2 else ("?", "?")
    dims = [str(want if want is not None else got) for want, got in zip(shape, free, strict=True)]
    return f"({', '.join(dims)})"


def check_matrix(name: str, M: Any, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``M`` as a new finite float 2-D array of ``shape`` or raise :class:`DimensionError`.

    ``None`` in ``shape`` leaves that dimension free (e.g. ``(n, None)`` for B with any number of
    inputs).
    """
    try:
        arr = np.array(M, dtype=float)
    except (TypeError, ValueError) as exc:
        want = _shape_text(shape, ())
        raise DimensionError(f"{name}: expected a real matrix of shape {want}, got {M!r}") from exc
    if arr.ndim != 2 or any(s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)):
        raise DimensionError(f"{name}: expected shape {_shape_text(shape, arr.shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DimensionError(f"{name}: entries must be finite")
    return arr


def check_square(name: str, M: Any) -> np.ndarray:
    """:func:`check_matrix` for a square matrix of any size."""
    arr = check_matrix(name, M, (None, None))
    if arr.shape[0] != arr.shape[1]:
        raise DimensionError(f"{name}: expected a square matrix, got shape {arr.shape}")
    return arr


def check_state_space(
    A: Any, B: Any, C: Any, D: Any = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` of ``x' = A x + B u``, ``y = C x + D u`` checked against each other: A square
    (n x n), B (n x m), C (p x n), D (p x m; zeros when None)."""
    A_ = check_square("A", A)
    n = A_.shape[0]
    B_ = check_matrix("B", B, (n, None))
    C_ = check_matrix("C", C, (None, n))
    shape_d = (C_.shape[0], B_.shape[1])
    return A_, B_, C_, np.zeros(shape_d) if D is None else check_matrix("D", D, shape_d)


def check_lambda_interval(lambda_interval: Any) -> tuple[float, float]:
    """``(lo, hi)`` with ``0 < lo <= hi``, both finite (eigenvalues of a valid H are positive)."""
    try:
        lo, hi = (float(v) for v in lambda_interval)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"lambda_interval: expected (lo, hi), got {lambda_interval!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"lambda_interval: ends must be finite, got ({lo}, {hi})")
    if lo <= 0.0:
        raise ValueError(f"lambda_interval: lo must be > 0 (eigenvalues of a valid H are positive), got {lo}")
    if lo > hi:
        raise ValueError(f"lambda_interval: lo ({lo}) must not exceed hi ({hi})")
    return lo, hi


def transposed(m: Any) -> np.ndarray:
    """``m.T`` for a matrix; for a stack of matrices ``(S, r, c)`` (one per run) the stack of their
    transposes ``(S, c, r)``. A view, laid out in memory as ``m.T`` is: a product takes the same
    BLAS path (and gives the same bits) as with the matrix transposed one by one."""
    a = np.asarray(m, dtype=float)
    return a.T if a.ndim == 2 else np.swapaxes(a, -1, -2)


def read_only(a: Any) -> np.ndarray:
    """A float copy of ``a`` that cannot be written (``a[...] = x`` raises ValueError)."""
    arr = np.array(a, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr
