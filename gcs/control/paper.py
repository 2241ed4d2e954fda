"""The paper's numbers that the ground station uses, defined once.

* The trim point of eq. (3): mass 10 kg, speed ``10 pi`` m/s, thrust 10 N.
* The eigenvalue interval of H that the FRFTC gain is certified on, ``[0.1, 5.5]``: it holds the
  spectra of the paper's line (0.1206 .. 3.53) and full (1, 5) graphs, also with a follower removed.

The input bounds of Table 2 (``|P| <= 45 N``, ``|beta_B| <= 1 rad``: the saturation range and the
diagonal of ``D_a`` in ``B_a = B D_a``) are defined once in :mod:`protocol.faults`
(``PAPER_INPUT_BOUNDS``, ``PAPER_SATURATION_LO/HI``), not here: the vehicles' actuators, which never
import ``gcs``, clip to the same range. Model (38)'s matrices are in :func:`model.paper_plant`.

Pure standard library (cheap to import, e.g. for command-line defaults).
"""

from __future__ import annotations

import math

__all__ = ["LAMBDA_INTERVAL", "MASS_KG", "SPEED_MPS", "THRUST_N"]

#: Trim point of eq. (3): m = 10 kg, V = 10 pi m/s (31.4), P = 10 N.
MASS_KG = 10.0
SPEED_MPS = 10.0 * math.pi
THRUST_N = 10.0

#: Eigenvalue interval of H = L + Delta certified by the default FRFTC design.
LAMBDA_INTERVAL: tuple[float, float] = (0.1, 5.5)
