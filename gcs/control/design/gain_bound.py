"""The gain bound of the FRFTC LMI: without one, gamma -> 0 while |K| -> inf.

The fault enters through the input channel (``B_a = B D_a``), so a larger gain always attenuates it
more; the LMI needs a regularization, reported with every design. Two kinds: a pole disk
(Chilali-Gahinet LMI region, the default) or a norm bound on the gain. Pure standard library.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

__all__ = ["DEFAULT_GAIN_BOUND", "GainBound"]


@dataclass(frozen=True)
class GainBound:
    """Regularization of the gain, without which gamma -> 0 while |K| -> inf.

    ``"disk"``: every eigenvalue of ``A + lam B K`` (lam in the interval) lies in the open disk
    ``|s + center| < radius`` (Chilali-Gahinet LMI region ``[[-r Y, c Y + AY + lam BW], [*, -r Y]] < 0``
    with the same Y). ``center - radius > 0`` is a guaranteed decay rate (1/s) and
    ``center + radius`` caps the fastest pole (rad/s), i.e. the bandwidth.
    ``"norm"``: ``||W||_2 <= norm_max`` and ``Y >= I``, hence ``||K||_2 <= norm_max``.
    Unused fields are 0.
    """

    kind: Literal["disk", "norm"]
    center: float = 0.0
    radius: float = 0.0
    norm_max: float = 0.0

    def __post_init__(self) -> None:
        if self.kind == "disk":
            if not (math.isfinite(self.center) and math.isfinite(self.radius) and self.radius > 0.0):
                raise ValueError(f"disk bound: radius must be positive and finite, got {self.radius}")
            if not self.center > self.radius:
                raise ValueError(
                    f"disk bound: center ({self.center}) must exceed radius ({self.radius}) "
                    "so that the disk lies in the open left half-plane"
                )
        elif self.kind == "norm":
            if not (math.isfinite(self.norm_max) and self.norm_max > 0.0):
                raise ValueError(f"norm bound: norm_max must be positive and finite, got {self.norm_max}")
        else:
            raise ValueError(f"gain bound kind must be 'disk' or 'norm', got {self.kind!r}")

    @classmethod
    def disk(cls, center: float, radius: float) -> GainBound:
        return cls("disk", center=float(center), radius=float(radius))

    @classmethod
    def disk_from_rates(cls, decay_rate_s: float, max_rate_s: float) -> GainBound:
        """Disk whose real-axis span is ``[-max_rate, -decay_rate]`` (1/s)."""
        return cls.disk((max_rate_s + decay_rate_s) / 2.0, (max_rate_s - decay_rate_s) / 2.0)

    @classmethod
    def norm(cls, norm_max: float) -> GainBound:
        return cls("norm", norm_max=float(norm_max))

    def description(self) -> str:
        if self.kind == "disk":
            return (
                f"poles of A + lam B K in the disk |s + {self.center:g}| < {self.radius:g} "
                f"(decay rate > {self.center - self.radius:g} 1/s, |s| < {self.center + self.radius:g} rad/s)"
            )
        return f"||K||_2 <= {self.norm_max:g} (||W||_2 <= {self.norm_max:g}, Y >= I)"

    def to_json(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "description": self.description()}


# Default: disk with real-axis span [-24, -0.1] 1/s (center 12.05, radius 11.95).
# Why a disk: it caps the bandwidth (fastest pole 24 rad/s, reached only at lam_hi = 5.5; ~4 rad/s at
# the leader's lam = 1), well below the 50 Hz tick's Nyquist rate (157 rad/s), and guarantees a decay
# margin for every lam in the interval; a norm bound (||W|| <= k, Y >= I) is scale-dependent and here
# needs ||K|| ~ 1e3 to be feasible at all, with no handle on the poles.
# Why these numbers: each axis of (38) is a double integrator whose loop gain scales with lam, and
# lam_hi / lam_lo = 55. The sum of a pole pair grows ~lam, so a decay ~0.2 at lam_lo forces ~ -24 at
# lam_hi: [-8, -0.2] is infeasible (cap 8 is infeasible even with decay 0.1). Minimizing gamma drives
# the gain to the disk's edge; the achieved poles span Re [-24.0, -0.22] over [0.1, 5.5] (the 0.1
# guarantee is not tight), i.e. the same bandwidth as the FLQR baseline (its fast pole is -23 at
# lam = 5.5). Cap 12 gave gamma 188 and lost to FLQR in the z channel (offline sim, Table 3 row 1&6);
# cap 24 gives gamma ~36 and a lower ACE than FLQR in every Table 3 row of the offline simulator.
DEFAULT_GAIN_BOUND = GainBound.disk_from_rates(decay_rate_s=0.1, max_rate_s=24.0)
