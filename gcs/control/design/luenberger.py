"""The Luenberger observer gain L of (13)-(14) by pole placement.

Pure: numpy, scipy (and the standard library).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.signal import place_poles

from gcs.control.checks import DimensionError
from gcs.control.design.designs import ObserverDesign
from gcs.control.model import AssumptionError, Plant, check_plant, undetectable_modes

__all__ = ["DEFAULT_OBSERVER_POLES", "observer_gain"]

# Luenberger poles (1/s). The estimate feeds the consensus law, so the estimation error must die well
# before the formation's dominant (slowest) modes, Re ~ -0.22..-0.35 for every lam: 3..4.5 1/s is
# ~10x faster, and about as fast as the fast pair at the leader's lam = 1 (~ -4.1). Faster poles only
# enlarge L, hence the -LC coupling in the LMI and the measurement-noise gain; distinct values
# because place_poles allows a multiplicity of at most rank(C) = 2.
DEFAULT_OBSERVER_POLES: tuple[float, ...] = (-3.0, -3.5, -4.0, -4.5)


def observer_gain(plant: Plant, poles: Sequence[complex] | None = None) -> ObserverDesign:
    """Luenberger gain L of (13)-(14): eig(A - L C) = ``poles`` by pole placement on (A^T, C^T).

    Default :data:`DEFAULT_OBSERVER_POLES` (-3, -3.5, -4, -4.5) 1/s for (38); for another n, a
    linear spread over [-3, -4.5]. Raises AssumptionError when (A, C) is not detectable.
    """
    plant = check_plant(plant)
    n = plant.n
    bad = undetectable_modes(plant.A, plant.C)
    if bad:
        raise AssumptionError(
            "(A,C) not detectable: no observer gain exists (unobservable modes with Re >= 0: "
            + ", ".join(f"{s.real:.4g}{s.imag:+.4g}j" for s in bad)
            + ")"
        )
    if poles is None:
        pl = np.array(DEFAULT_OBSERVER_POLES if n == 4 else np.linspace(-3.0, -4.5, n), dtype=complex)
    else:
        pl = np.asarray(poles, dtype=complex).ravel()
    if pl.size != n:
        raise DimensionError(f"poles: expected {n} poles, got {pl.size}")
    if np.any(pl.real >= 0.0):
        raise ValueError(f"poles: observer poles must have negative real parts, got {pl.tolist()}")
    if np.all(pl.imag == 0):
        pl_arg: np.ndarray = pl.real
    else:
        pl_arg = pl
    try:
        res = place_poles(plant.A.T, plant.C.T, pl_arg)
    except ValueError as exc:
        raise ValueError(f"poles: cannot place {pl.tolist()}: {exc}") from exc
    Lg = np.asarray(res.gain_matrix, dtype=float).T
    return ObserverDesign(
        L=Lg, poles=tuple(complex(v) for v in pl), method=f"place_poles({res.computed_poles.size})"
    )
