"""The simulated vehicle's parameter table (pure: no I/O).

Names follow ArduPlane where ArduPlane has the parameter (see :mod:`protocol.mavlink` for each name's
origin) and ``SIM_*`` for the fault-injection knobs. Values are floats on the wire (PARAM_VALUE is a
float); integer parameters are rounded on :meth:`ParamStore.set` and reported as MAV_PARAM_TYPE_INT32
by the endpoint (``ParamSpec.is_int``).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from protocol import ardupilot

__all__ = ["PARAM_SPECS", "ParamError", "ParamSpec", "ParamStore"]

#: Longest parameter name MAVLink's PARAM_* messages carry.
PARAM_NAME_MAX = 16


class ParamError(ValueError):
    """Unknown parameter name or a value outside the parameter's range."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), default, inclusive range [lo, hi], integer flag, doc, units."""

    name: str
    default: float
    lo: float
    hi: float
    is_int: bool
    doc: str
    units: str

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_NAME_MAX):
            raise ParamError(f"parameter name {self.name!r} must have 1..{PARAM_NAME_MAX} characters")
        if not (self.lo <= self.default <= self.hi):
            raise ParamError(f"{self.name}: default {self.default} outside [{self.lo}, {self.hi}]")


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(ardupilot.SYSID_THISMAV, 1, 1, 255, True,
              "MAVLink system id of this vehicle (set at start-up; read-only afterwards)", ""),
    ParamSpec(ardupilot.MAV_GCS_SYSID, ardupilot.GCS_SYSID_DEFAULT, 1, 255, True,
              "System id of the GCS whose HEARTBEATs feed the GCS failsafe", ""),
    ParamSpec(ardupilot.GUID_TIMEOUT, 3.0, 0.1, 5.0, False,
              "GUIDED: no setpoint for this long -> LOITER at the current position (ArduPilot 3 s, 0.1..5)",
              "s"),
    ParamSpec(ardupilot.FS_GCS_ENABL, 0, 0, 1, True,
              "GCS failsafe: 1 = act on loss of GCS HEARTBEAT for FS_LONG_TIMEOUT", ""),
    ParamSpec(ardupilot.FS_LONG_TIMEOUT, 5.0, 1.0, 300.0, False,
              "Long failsafe timeout (ArduPlane default 5 s)", "s"),
    ParamSpec(ardupilot.FS_LONG_ACTN, 1, 0, 2, True,
              "Long failsafe action: 0 continue (RTL from MANUAL), 1 RTL, 2 glide (LOITER hold here)", ""),
    ParamSpec(ardupilot.WP_LOITER_RAD, 200, -32767, 32767, True,
              "Loiter radius (negative: counter-clockwise); |r| below 10 m is flown as 10 m", "m"),
    ParamSpec(ardupilot.AIRSPEED_CRUISE, 10.0 * math.pi, 5.0, 60.0, False,
              "Cruise airspeed for LOITER/RTL (the paper's operating point 10*pi m/s)", "m/s"),
    ParamSpec(ardupilot.AIRSPEED_MIN, 15.0, 5.0, 60.0, False,
              "Lowest airspeed the autopilot commands (stall 12 m/s)", "m/s"),
    ParamSpec(ardupilot.AIRSPEED_MAX, 45.0, 5.0, 80.0, False,
              "Highest airspeed the autopilot commands", "m/s"),
    ParamSpec(ardupilot.SIGNING_REQUIRE, 0, 0, 1, True,
              "1 = with a signing key, reject unsigned commands and setpoints", ""),
    ParamSpec(ardupilot.SIM_FLT_TYPE, 0, 0, 3, True,
              "Actuator fault: 0 none, 1 constant mu, 2 sin^2/cos^2 profile, 3 failure (mu = 1)", ""),
    ParamSpec(ardupilot.SIM_FLT_MU_P, 0.0, 0.0, 1.0, False,
              "Thrust fault rate mu_P (type 1) or amplitude a_P (type 2)", ""),
    ParamSpec(ardupilot.SIM_FLT_MU_B, 0.0, 0.0, 1.0, False,
              "Sideslip fault rate mu_beta (type 1) or amplitude a_beta (type 2)", ""),
    ParamSpec(ardupilot.SIM_FLT_PERIOD, 20.0, 0.1, 3600.0, False,
              "T of mu_P = a sin^2(pi t / T), mu_beta = a cos^2(pi t / T) (paper: 20 s)", "s"),
    ParamSpec(ardupilot.SIM_FLT_START, 0.0, 0.0, 1.0e9, False,
              "Fault start, vehicle time; 0 = when the fault parameters are set", "s"),
    ParamSpec(ardupilot.SIM_FLT_T0, 0.0, 0.0, 1.0e9, False,
              "Vehicle time of t = 0 of the sin^2/cos^2 profile; 0 = the vehicle's boot", "s"),
    ParamSpec(ardupilot.SIM_SAT_ENABLE, 0, 0, 1, True,
              "Actuator saturation: 1 = clip |P| <= SIM_SAT_P_MAX, |beta| <= SIM_SAT_B_MAX", ""),
    ParamSpec(ardupilot.SIM_SAT_P_MAX, 45.0, 0.1, 1000.0, False,
              "Thrust saturation bound (paper: 45 N)", "N"),
    ParamSpec(ardupilot.SIM_SAT_B_MAX, 1.0, 0.01, 1.5, False,
              "Sideslip saturation bound (paper: 1 rad)", "rad"),
    ParamSpec(ardupilot.SIM_LINK_CUT, 0, 0, 1, True,
              "Communication fault: 1 = the vehicle's MAVLink link is cut", ""),
    ParamSpec(ardupilot.SIM_LINK_CUT_S, 0.0, 0.0, 3600.0, False,
              "Timed link cut: silent this long from the next step, then back by itself (0 = off)", "s"),
)

_SPEC_BY_NAME: dict[str, ParamSpec] = {s.name: s for s in PARAM_SPECS}
_INDEX_BY_NAME: dict[str, int] = {s.name: i for i, s in enumerate(PARAM_SPECS)}
assert len(_SPEC_BY_NAME) == len(PARAM_SPECS), "duplicate parameter names"

ParamCallback = Callable[[str, float], None]


def _lookup(name: str) -> ParamSpec:
    key = name.strip().rstrip("\x00").upper() if isinstance(name, str) else name
    spec = _SPEC_BY_NAME.get(key)
    if spec is None:
        close = difflib.get_close_matches(str(key), list(_SPEC_BY_NAME), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ParamError(f"unknown parameter {name!r}{hint}")
    return spec


def _coerce(spec: ParamSpec, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ParamError(f"{spec.name}: value {value!r} is not a number") from exc
    if not math.isfinite(v):
        raise ParamError(f"{spec.name}: value {v} is not finite")
    if spec.is_int:
        v = float(round(v))
    if not (spec.lo <= v <= spec.hi):
        unit = f" {spec.units}" if spec.units else ""
        raise ParamError(f"{spec.name}: value {value} outside [{spec.lo:g}, {spec.hi:g}]{unit}")
    return v


class ParamStore:
    """Validated parameter values in :data:`PARAM_SPECS` order, with change notification.

    Names are matched case-insensitively (PARAM_SET names arrive NUL-padded; trailing NULs are
    stripped). :attr:`version` counts accepted changes; :meth:`subscribe` registers
    ``callback(name, value)`` called after every accepted :meth:`set`.
    """

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._values: dict[str, float] = {s.name: float(s.default) for s in PARAM_SPECS}
        self._callbacks: list[ParamCallback] = []
        self.version = 0
        for name, value in (overrides or {}).items():
            spec = _lookup(name)
            self._values[spec.name] = _coerce(spec, value)

    @property
    def count(self) -> int:
        return len(PARAM_SPECS)

    def __len__(self) -> int:
        return len(PARAM_SPECS)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name.strip().rstrip("\x00").upper() in _SPEC_BY_NAME

    def names(self) -> list[str]:
        return [s.name for s in PARAM_SPECS]

    def spec(self, name: str) -> ParamSpec:
        return _lookup(name)

    def index(self, name: str) -> int:
        return _INDEX_BY_NAME[_lookup(name).name]

    def name_at(self, i: int) -> str:
        if not (0 <= i < len(PARAM_SPECS)):
            raise ParamError(f"parameter index {i} outside 0..{len(PARAM_SPECS) - 1}")
        return PARAM_SPECS[i].name

    def get(self, name: str) -> float:
        v = self._values.get(name)  # fast path: the canonical name (every call site in the simulator)
        return v if v is not None else self._values[_lookup(name).name]

    def validate(self, name: str, value: float) -> float:
        """The value :meth:`set` would store (int parameters rounded), without storing it; ParamError
        for an unknown name, a non-number, NaN/inf or a value outside the range."""
        return _coerce(_lookup(name), value)

    def set(self, name: str, value: float) -> float:
        """Validate, store and return the stored value (int parameters rounded); ParamError if invalid."""
        spec = _lookup(name)
        v = _coerce(spec, value)
        self._values[spec.name] = v
        self.version += 1
        for cb in list(self._callbacks):  # every accepted set notifies, even with an unchanged value
            cb(spec.name, v)
        return v

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def subscribe(self, callback: ParamCallback) -> Callable[[], None]:
        """Call ``callback(name, value)`` after each accepted set; returns an unsubscribe function."""
        self._callbacks.append(callback)

        def _unsubscribe() -> None:
            if callback in self._callbacks:
                self._callbacks.remove(callback)

        return _unsubscribe
