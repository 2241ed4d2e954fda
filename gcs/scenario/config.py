"""Scenario configuration of the offline simulation (pydantic v2), loaded from TOML files.

A scenario is a combination of Table 2's fault scenarios (``table2 = [2, 5]`` is Table 3's row
"2&5") plus every choice the paper leaves open, each a named field with a documented default:

* ``control.omega_rad_s = pi/20``: the paper prints ``A1`` with ``pi/10`` and a 200 m circle,
  yet a speed of ``10 pi`` m/s; ``V = omega R`` holds for ``pi/20`` with ``R = 200`` m (31.4 m/s,
  the operating point of model (38)). ``pi/10`` would need 63 m/s and a thrust feedforward of
  197 N, four times the saturation bound, which Table 3's moderate saturated errors rule out.
* ``faults.faulted_followers = [1]``: Table 3's leader columns are 0 in every row, follower 1's
  errors are the largest (twice F2-F4's on the full graph, about equal to theirs on the line)
  and Fig. 12 shows follower 1's inputs: the actuator faults (and saturation) sit on follower 1.
* ``faults.start_s = 20`` ("UAV failures will be injected at t = 20 s in all simulations"),
  saturation from the same time by default (``faults.saturation_start_s``),
  ``faults.topology_event_s = 10`` (communication events at 10 s).
* ``formation``: ``h_i = [10 i, 10 i, 0, 0]``, followers start at ``X v(0) + h_i`` plus
  ``initial_error = [5, -5, 0, 0]``; observers start at the true state plus ``observer_error``.
* ``sim.observer_input = "applied"``: each Luenberger observer is fed the actuator output the
  vehicle applied (the vehicles report it in telemetry). This is what eq. (13) writes (the same
  ``u_i`` in plant and observer) and what makes the error dynamics (14), ``delta' = (A - LC) delta``,
  true under faults; it also reproduces the paper's FRFTC row 1&6 (ACE 0.05). ``"commanded"`` feeds
  the command (a GCS blind to the actuators: then ``delta' = (A - LC) delta - B mu u`` and the fault
  hides in the estimate); ``"clipped"`` clips the command to the known range while saturated.
* ``sim.l2 = "integral"`` (``sum e^2 dt``, m^2 s, sample-rate independent) or ``"sum"`` (eq. 39
  read literally, m^2); window ``[20, 40)`` s.
* ``sim.feedforward_midpoint = true``: a held input lags a moving reference by half a step; the
  feedforward terms are taken half a step ahead so the leader tracks its circle to O(dt^2).
* ``control.lambda_interval = (0.1, 5.5)``: the synthesis default; Theorem 2 asks the LMI for
  every eigenvalue of the graphs in use, and this holds the spectra of the line (0.1206 .. 3.53) and
  full (1, 5) graphs, also with a follower removed; a visited spectrum outside the interval is
  reported in the run's design info as ``covers = false``.
* ``control.do_gain = 2``: the distributed observer's gain ``c`` (error decay ``c lambda_min(H)``).
* FLQR's ``eps_min`` is the minimum over every topology the scenario visits of ``lambda_min(H)``
  (over the followers still in the graph), so its Riccati design holds on all of them, as the
  paper's ``epsilon_min`` of ``H_sigma(t)`` requires.
"""

from __future__ import annotations

import math
import tomllib
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from gcs.control import paper
from protocol.faults import PAPER_SATURATION_HI, PAPER_SATURATION_LO

Finite = Annotated[float, Field(allow_inf_nan=False)]


class FieldError(ValueError):
    """A cross-field check that failed, naming the field it blames (relative to the model that
    raises it): pydantic reports a model validator's error at the model's own location (``<root>``
    for the scenario), so :func:`load_scenario` appends ``field`` to that location."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


class Method(StrEnum):
    FRFTC = "FRFTC"
    FLQR = "FLQR"


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SimConfig(_Frozen):
    dt_s: float = Field(
        default=0.01, gt=0.0, le=0.5, description="integrator step [s] (exact ZOH, inputs held)"
    )
    duration_s: float = Field(default=40.0, gt=0.0, le=3600.0, description="simulated time [s]")
    window_s: tuple[Finite, Finite] = Field(default=(20.0, 40.0), description="ACE window [t0, t1) [s]")
    l2: Literal["integral", "sum"] = Field(
        default="integral", description="squared L2 norm: sum e^2 dt or sum e^2"
    )
    observer_input: Literal["commanded", "clipped", "applied"] = Field(
        default="applied",
        description="input fed to the Luenberger observers: the actuator output the vehicle applied "
        "(eq. 13-14, default); the command; the command clipped to the "
        "known actuator range while saturation is active (anti-windup: the GCS knows the limits, not "
        "the fault); or the faulty actuator output",
    )
    feedforward_midpoint: bool = Field(
        default=True,
        description="evaluate the feedforward U v (leader) and U vhat (followers) at the middle of the held "
        "step, e^{A1 dt/2} v: compensates the zero-order hold's half-step lag "
        "(dt/2 * 31 m/s = 0.16 m at 100 Hz)",
    )

    @model_validator(mode="after")
    def _window(self) -> SimConfig:
        t0, t1 = self.window_s
        if not (0.0 <= t0 < t1):
            raise FieldError("window_s", f"must satisfy 0 <= t0 < t1, got {self.window_s}")
        if t1 > self.duration_s + 1e-9:
            raise FieldError("window_s", f"end {t1} s is after duration_s {self.duration_s} s")
        if self.duration_s / self.dt_s > 2_000_000:
            raise FieldError("duration_s", "duration_s / dt_s exceeds 2e6 steps")
        return self


class ControlConfig(_Frozen):
    omega_rad_s: float = Field(
        default=math.pi / 20, gt=0.0, le=10.0, description="leader circle rate [rad/s]"
    )
    radius_m: float = Field(default=200.0, gt=0.0, le=1e5, description="leader circle radius [m]")
    lambda_interval: tuple[Finite, Finite] = Field(
        default=paper.LAMBDA_INTERVAL,
        description="eigenvalue interval of H certified by the FRFTC LMI [-] (synthesis default; holds the "
        "spectra of the paper's line, 0.1206..3.53, and full, 1..5, graphs with margins)",
    )
    K: list[list[Finite]] | None = Field(
        default=None, description="explicit 2x4 feedback gain (overrides synthesis)"
    )
    L: list[list[Finite]] | None = Field(
        default=None, description="explicit 4x2 observer gain (overrides design)"
    )
    observer_poles: list[Finite] | None = Field(
        default=None, description="4 observer poles [1/s] (place A - L C; ignored when L is given)"
    )
    do_gain: float = Field(default=2.0, gt=0.0, le=1000.0, description="distributed observer gain c [1/s]")

    @field_validator("lambda_interval")
    @classmethod
    def _interval(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 < v[0] < v[1]:
            raise ValueError(f"lambda_interval must satisfy 0 < lo < hi, got {v}")
        return v

    @field_validator("K")
    @classmethod
    def _k(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is not None and (len(v) != 2 or any(len(r) != 4 for r in v)):
            raise ValueError("K must be 2x4 (2 rows of 4)")
        return v

    @field_validator("L")
    @classmethod
    def _l(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is not None and (len(v) != 4 or any(len(r) != 2 for r in v)):
            raise ValueError("L must be 4x2 (4 rows of 2)")
        return v

    @field_validator("observer_poles")
    @classmethod
    def _poles(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 4 or any(p >= 0 for p in v)):
            raise ValueError("observer_poles must be 4 negative real numbers")
        return v


class FormationConfig(_Frozen):
    n_followers: int = Field(default=4, ge=1, le=200, description="number of followers")
    spacing_m: float = Field(default=10.0, ge=0.0, le=1e4, description="h_i = [s i, s i, 0, 0] [m]")
    h: list[list[Finite]] | None = Field(
        default=None, description="explicit formation vectors, N rows of 4 [m, m, m/s, rad]"
    )
    initial_error: tuple[Finite, Finite, Finite, Finite] = Field(
        default=(5.0, -5.0, 0.0, 0.0),
        description="followers' initial offset from X v(0) + h_i [m, m, m/s, rad]",
    )
    observer_error: tuple[Finite, Finite, Finite, Finite] = Field(
        default=(0.0, 0.0, 0.0, 0.0), description="Luenberger observers' initial error xhat(0) - x(0)"
    )
    do_error: tuple[Finite, Finite] = Field(
        default=(0.0, 0.0), description="distributed observers' vhat(0) - v0(0) [m]"
    )

    @model_validator(mode="after")
    def _h(self) -> FormationConfig:
        if self.h is not None and (len(self.h) != self.n_followers or any(len(r) != 4 for r in self.h)):
            raise FieldError("h", f"must have n_followers = {self.n_followers} rows of 4")
        return self


class FaultConfig(_Frozen):
    faulted_followers: list[int] = Field(
        default=[1], description="followers with the actuator fault/saturation"
    )
    leader_faulted: bool = Field(default=False, description="also fault the leader (node 0)")
    start_s: float = Field(
        default=20.0, ge=0.0, description="fault injection time [s] (Table 2 scenarios 1-4)"
    )
    saturation_start_s: float | None = Field(
        default=None, ge=0.0, description="saturation from [s] (default start_s)"
    )
    constant_mu: tuple[float, float] = Field(default=(0.1, 0.1), description="scenario 1: (mu_P, mu_beta)")
    sincos_amplitude: float = Field(
        default=0.9, ge=0.0, le=1.0, description="scenario 2: amplitude of sin^2/cos^2"
    )
    sincos_half_period_s: float = Field(
        default=20.0, gt=0.0, description="scenario 2: T of sin^2(pi t / T) [s]"
    )
    saturation_lo: tuple[Finite, Finite] = Field(
        default=PAPER_SATURATION_LO, description="scenario 3 lower bounds [N, rad]"
    )
    saturation_hi: tuple[Finite, Finite] = Field(
        default=PAPER_SATURATION_HI, description="scenario 3 upper bounds [N, rad]"
    )
    topology_event_s: float = Field(
        default=10.0, ge=0.0, description="scenarios 5-7: time of the graph event [s]"
    )
    link_loss_follower: int = Field(default=4, ge=1, description="scenario 7: follower that loses all links")
    cut_follower: int | None = Field(
        default=None, ge=1, description="follower cut out of the graph (Fig. 14)"
    )
    cut_s: float = Field(default=25.0, ge=0.0, description="time of the cut [s]")

    @field_validator("constant_mu")
    @classmethod
    def _mu(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0.0 <= r <= 1.0 for r in v):
            raise ValueError("fault rates must lie in [0, 1]")
        return v

    @field_validator("faulted_followers")
    @classmethod
    def _ff(cls, v: list[int]) -> list[int]:
        if any(i < 1 for i in v) or len(set(v)) != len(v):
            raise ValueError("faulted_followers must be distinct follower ids >= 1")
        return v

    @model_validator(mode="after")
    def _sat(self) -> FaultConfig:
        if not all(lo < hi for lo, hi in zip(self.saturation_lo, self.saturation_hi, strict=True)):
            raise FieldError("saturation_lo", "must be below saturation_hi")
        return self


class ScenarioConfig(_Frozen):
    """One scenario file: a Table 2 combination plus its open choices."""

    name: str = Field(..., min_length=1, max_length=80, description="label, e.g. Table 3's '2&5'")
    description: str = ""
    table2: list[int] = Field(default_factory=list, description="Table 2 scenario numbers (1-7) combined")
    initial_topology: Literal["full", "line"] | None = Field(
        default=None, description="graph at t = 0 (default: line for scenario 6, else full)"
    )
    methods: list[Method] = Field(default=[Method.FRFTC, Method.FLQR], min_length=1)
    sim: SimConfig = Field(default_factory=SimConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    formation: FormationConfig = Field(default_factory=FormationConfig)
    faults: FaultConfig = Field(default_factory=FaultConfig)

    @field_validator("table2")
    @classmethod
    def _codes(cls, v: list[int]) -> list[int]:
        if any(c not in range(1, 8) for c in v) or len(set(v)) != len(v):
            raise ValueError(f"table2 entries must be distinct scenario numbers 1..7, got {v}")
        if 5 in v and 6 in v:
            raise ValueError("scenarios 5 and 6 are opposite switches; combine at most one")
        if 4 in v and (1 in v or 2 in v):
            raise ValueError("scenario 4 (failure, mu = 1) excludes the partial faults 1 and 2")
        if 1 in v and 2 in v:
            raise ValueError("scenarios 1 and 2 are alternative fault profiles; combine at most one")
        return v

    @model_validator(mode="after")
    def _ids(self) -> ScenarioConfig:
        n = self.formation.n_followers
        f = self.faults
        for i in f.faulted_followers:
            if i > n:
                raise FieldError("faults.faulted_followers", f"faulted follower {i} > n_followers {n}")
        if 7 in self.table2 and f.link_loss_follower > n:
            raise FieldError(
                "faults.link_loss_follower", f"follower {f.link_loss_follower} > n_followers {n}"
            )
        if f.cut_follower is not None and f.cut_follower > n:
            raise FieldError("faults.cut_follower", f"follower {f.cut_follower} > n_followers {n}")
        if self.sim.duration_s < self.sim.window_s[1] - 1e-9:
            raise FieldError("sim.duration_s", "duration shorter than the ACE window")
        return self

    @property
    def label(self) -> str:
        return self.name

    def start_topology(self) -> str:
        if self.initial_topology is not None:
            return self.initial_topology
        return "line" if 6 in self.table2 else "full"


class ScenarioFileError(ValueError):
    """A scenario file that cannot be read, parsed or validated; the message names file and field."""


def _describe(e: Any) -> str:
    """One pydantic error as ``field 'a.b': message``; a :class:`FieldError` adds its own field."""
    loc = [str(p) for p in e["loc"]]
    msg = str(e["msg"])
    err = (e.get("ctx") or {}).get("error")
    if isinstance(err, FieldError):
        loc.append(err.field)
        msg = str(err)
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    return f"field '{'.'.join(loc) or '<scenario>'}': {msg}"


def load_scenario(path: str | Path) -> ScenarioConfig:
    """Read and validate a scenario TOML file; raises :class:`ScenarioFileError` with one message."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ScenarioFileError(f"{p}: cannot read scenario file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioFileError(f"{p}: not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioFileError(f"{p}: TOML syntax error: {exc}") from None
    try:
        return ScenarioConfig.model_validate(data)
    except ValidationError as exc:
        parts = [_describe(e) for e in exc.errors()]
        raise ScenarioFileError(f"{p}: invalid scenario: " + "; ".join(parts)) from None


SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"

#: Table 3's rows in the paper's order, by file stem.
TABLE3_ROWS: tuple[str, ...] = ("row_2_5", "row_1_6", "row_2_6", "row_3_6", "row_1_3_6", "row_2_3_6")
FIGURE_SCENARIOS: tuple[str, ...] = ("fig13_link_loss", "fig14_cut", "fig14_nocut")


def shipped_scenario(stem: str) -> ScenarioConfig:
    return load_scenario(SCENARIO_DIR / f"{stem}.toml")
