"""Input checks of the schema's commands and ticks; each error names the field it rejects."""

from __future__ import annotations

import math
from typing import Any

from .types import SecurityCommandError, SecurityInputError

__all__ = ["check_interval", "check_time", "fmt_spectrum"]


def check_time(t_s: Any, t_last: float) -> float:
    """``t_s`` as a float: finite and not earlier than ``t_last`` (the injected clock never runs back)."""
    if isinstance(t_s, bool):
        raise SecurityInputError(f"t_s: expected a number of seconds, got {t_s!r}")
    try:
        t = float(t_s)
    except (TypeError, ValueError) as exc:
        raise SecurityInputError(f"t_s: expected a number of seconds, got {t_s!r}") from exc
    if not math.isfinite(t):
        raise SecurityInputError(f"t_s: must be finite, got {t}")
    if t < t_last:
        raise SecurityInputError(f"t_s: {t} is earlier than the last call's {t_last}")
    return t


def check_interval(lam_lo: Any, lam_hi: Any) -> tuple[float, float]:
    """A certified eigenvalue interval: finite, ``0 < lam_lo <= lam_hi``."""
    if isinstance(lam_lo, bool) or isinstance(lam_hi, bool):
        raise SecurityCommandError(f"gain_updated: lam_lo/lam_hi must be numbers, got {lam_lo!r}, {lam_hi!r}")
    try:
        lo, hi = float(lam_lo), float(lam_hi)
    except (TypeError, ValueError) as exc:
        raise SecurityCommandError(
            f"gain_updated: lam_lo/lam_hi must be numbers, got {lam_lo!r}, {lam_hi!r}"
        ) from exc
    if not (math.isfinite(lo) and math.isfinite(hi)) or not 0.0 < lo <= hi:
        raise SecurityCommandError(f"gain_updated: need finite 0 < lam_lo <= lam_hi, got [{lo}, {hi}]")
    return lo, hi


def fmt_spectrum(eigs: tuple[float, ...]) -> str:
    """Eigenvalues for a reason text: all of them up to 6, else the range."""
    if not eigs:
        return "no active follower"
    if len(eigs) <= 6:
        return "eigenvalues of H " + ", ".join(f"{e:.4g}" for e in eigs)
    return f"eigenvalues of H in [{eigs[0]:.4g}, {eigs[-1]:.4g}] ({len(eigs)})"
