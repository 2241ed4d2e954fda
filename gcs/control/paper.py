"""The paper's numbers that the ground station uses, defined once.

* Input bounds (Table 2, scenario 3): ``|P| <= 45 N``, ``|beta_B| <= 1 rad``. They are the actuator
  saturation range and the diagonal of ``D_a`` (the fault input ``B_a = B D_a``) in the H-infinity
  design. Their one definition is :data:`protocol.faults.PAPER_INPUT_BOUNDS`, because the vehicles'
  actuators (``vehicle_sim``, which never imports ``gcs``) clip to the same range; this module
  re-exports it for the control side.
* The trim point of eq. (3): mass 10 kg, speed ``10 pi`` m/s, thrust 10 N.
* The eigenvalue interval of H that the FRFTC gain is certified on, ``[0.1, 5.5]``: it holds the
  spectra of the paper's line (0.1206 .. 3.53) and full (1, 5) graphs, also with a follower removed.

Pure: standard library (and ``protocol.faults``).
"""

from __future__ import annotations

import math

from protocol.faults import PAPER_INPUT_BOUNDS, PAPER_SATURATION_HI, PAPER_SATURATION_LO

__all__ = [
    "INPUT_BOUNDS",
    "LAMBDA_INTERVAL",
    "MASS_KG",
    "SATURATION_HI",
    "SATURATION_LO",
    "SPEED_MPS",
    "THRUST_N",
]

#: Diagonal of D_a: (45 N, 1 rad).
INPUT_BOUNDS: tuple[float, float] = PAPER_INPUT_BOUNDS
#: Saturation range of scenario 3: P in [-45, 45] N, beta_B in [-1, 1] rad.
SATURATION_LO: tuple[float, float] = PAPER_SATURATION_LO
SATURATION_HI: tuple[float, float] = PAPER_SATURATION_HI

#: Trim point of eq. (3): m = 10 kg, V = 10 pi m/s (31.4), P = 10 N.
MASS_KG = 10.0
SPEED_MPS = 10.0 * math.pi
THRUST_N = 10.0

#: Eigenvalue interval of H = L + Delta certified by the default FRFTC design.
LAMBDA_INTERVAL: tuple[float, float] = (0.1, 5.5)
