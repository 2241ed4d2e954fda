"""The one cache of finished designs (observer gain, FRFTC, FLQR) and the default design.

Designs are deterministic functions of their inputs and take from milliseconds (observer) to a
tenth of a second (FRFTC), so the offline simulator, ``gcs synth`` and the live service ask this
cache instead of keeping their own. What it hands out is immutable (frozen dataclasses whose arrays
are read-only), so one object can be shared by every caller and thread: nobody can alter a design
another one is flying with. Thread-safe: the table is guarded by a lock, designs are computed
outside it (a worker thread's synthesis never blocks a lookup); two threads asking for the same
new design may both compute it, and both get the object stored first. Bounded (least recently used
out first). Failed designs are cached too (they are results, see :class:`designs.DesignError`).

Pure: numpy (and the standard library; the designs need scipy and cvxpy).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import Any, TypeVar

import numpy as np

from gcs.control import paper
from gcs.control.checks import check_lambda_interval
from gcs.control.design.designs import FlqrDesign, FrftcDesign, ObserverDesign
from gcs.control.design.flqr import synthesize_flqr
from gcs.control.design.frftc_lmi import synthesize_frftc
from gcs.control.design.gain_bound import DEFAULT_GAIN_BOUND, GainBound
from gcs.control.design.luenberger import observer_gain
from gcs.control.model import Plant, check_assumption1, check_plant, paper_plant

__all__ = [
    "DESIGNS",
    "DesignCache",
    "cached_flqr_design",
    "cached_frftc_design",
    "cached_observer_design",
    "default_design",
]

T = TypeVar("T")


class DesignCache:
    """Immutable designs by a hashable key of their inputs (LRU, at most ``maxsize`` entries)."""

    def __init__(self, maxsize: int = 64) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def get(self, key: Hashable, compute: Callable[[], T]) -> T:
        """The design stored under ``key``, computing (outside the lock) and storing it on a miss."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = compute()
        with self._lock:
            stored = self._items.setdefault(key, value)
            self._items.move_to_end(key)
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)
            return stored


#: The process-wide design cache.
DESIGNS = DesignCache()


def _arrays_key(*arrays: Any) -> tuple[tuple[tuple[int, ...], bytes], ...]:
    # Exact bytes: designs are keyed by the very numbers they were computed from.
    out = []
    for a in arrays:
        arr = np.ascontiguousarray(a, dtype=float)
        out.append((arr.shape, arr.tobytes()))
    return tuple(out)


def _plant_key(plant: Plant) -> tuple[tuple[tuple[int, ...], bytes], ...]:
    return _arrays_key(plant.A, plant.B, plant.C, plant.D)


def cached_observer_design(plant: Plant, poles: Sequence[complex] | None = None) -> ObserverDesign:
    """:func:`luenberger.observer_gain`, cached."""
    plant = check_plant(plant)
    pk = None if poles is None else tuple(complex(p) for p in np.asarray(poles, dtype=complex).ravel())
    return DESIGNS.get(("observer", _plant_key(plant), pk), lambda: observer_gain(plant, poles))


def cached_frftc_design(
    plant: Plant,
    L: Any,
    lambda_interval: tuple[float, float] = paper.LAMBDA_INTERVAL,
    bound: GainBound | None = None,
) -> FrftcDesign:
    """:func:`frftc_lmi.synthesize_frftc` with the default ``eps_yo`` and ``grid``, cached."""
    plant = check_plant(plant)
    interval = check_lambda_interval(lambda_interval)
    bound = DEFAULT_GAIN_BOUND if bound is None else bound
    key = ("frftc", _plant_key(plant), _arrays_key(L), interval, bound)
    return DESIGNS.get(key, lambda: synthesize_frftc(plant, L, interval, bound=bound))


def cached_flqr_design(plant: Plant, eps_min: float) -> FlqrDesign:
    """:func:`flqr.synthesize_flqr` with the default margin, cached."""
    plant = check_plant(plant)
    eps = float(eps_min)
    return DESIGNS.get(("flqr", _plant_key(plant), eps), lambda: synthesize_flqr(plant, eps))


def default_design(
    plant: Plant | None = None,
    lambda_interval: tuple[float, float] = paper.LAMBDA_INTERVAL,
    bound: GainBound | None = None,
) -> tuple[FrftcDesign, ObserverDesign]:
    """Default observer (:data:`luenberger.DEFAULT_OBSERVER_POLES`) and FRFTC gain (``bound``,
    default :data:`gain_bound.DEFAULT_GAIN_BOUND`) for ``plant`` (default (38)) on
    ``lambda_interval``; cached. Raises AssumptionError when Assumption 1 fails."""
    plant = paper_plant() if plant is None else check_plant(plant)
    interval = check_lambda_interval(lambda_interval)
    check_assumption1(plant)
    obs = cached_observer_design(plant)
    return cached_frftc_design(plant, obs.L, interval, bound), obs
