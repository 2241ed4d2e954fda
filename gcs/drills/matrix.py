"""The drill matrix: a TOML file parsed once, at the edge, into frozen pydantic models.

Layout (see ``gcs/drills/default.toml``)::

    [defaults]              # every drill inherits these (a drill may override each one)
    vehicles = 5            # fleet size: leader sysid 1, followers 2..N
    settle_m = 3.0          # formation converged: every follower within this of its slot, m ...
    settle_hold_s = 2.0     # ... for this long, s
    settle_timeout_s = 40.0 # no convergence within this: the drill fails without being flown, s
    horizon_s = 30.0        # observe at most this long after the drill starts (t = 0), s
    serve_args = []         # extra `gcs serve` options (empty: the shipped defaults)

    [[drill]]
    name = "follower_cut_8s"
    actions = [{ at_s = 0.0, do = "cut", sysid = 3 }, { at_s = 8.0, do = "restore", sysid = 3 }]
    expect = [{ type = "decision_absent", kind = "isolate" }, ...]

Actions (``do``), all carried out from outside: ``cut`` / ``restore`` (fleet control port),
``set`` (a parameter through the control port: ``name``, ``value``), ``fault`` (``mu`` or
``failure = true``: the SIM_FLT_* writes), ``push`` (move the vehicle ``north_m``/``east_m`` on the
control port), ``stall`` (SIGSTOP of ``process = "gcs"|"fleet"`` for ``duration_s``), ``mode``
(an operator's DO_SET_MODE through the forwarding port), ``isolate`` / ``rejoin`` (``gcs cmd`` over
Zenoh), ``set_topology`` (``edges``, ``pinned``).

Expectations (``type``), evaluated by :mod:`gcs.drills.measure`; times are s from the drill's start,
``sysids`` is a list or ``"followers"``, ``"others"`` (followers the drill's actions do not name),
``"targets"`` (the ones they name) or ``"all"``:

* ``decision_occurs`` / ``decision_absent``: a decision event of ``kind`` (for ``sysid``, any when
  omitted) inside ``[from_s, to_s]`` (default: the whole observation);
* ``error_max``: every listed follower's formation error (forwarding-port position against the
  service's published slot) stays <= ``max_m`` over ``[from_s, to_s]``;
* ``recovery``: the listed followers are all within ``within_m`` for ``hold_s`` s, starting at some
  time in ``[from_s, by_s]``;
* ``final_mode``: the listed vehicles are in ``mode`` (HEARTBEAT custom_mode) at the end, having
  been in it for ``hold_s`` s after ``from_s``;
* ``mode_absent``: no listed vehicle reports ``mode`` (HEARTBEAT) at any time in the window;
* ``status_absent``: no listed vehicle is published with a ``status`` (e.g. ``"lost"``) in the window;
* ``command_ok``: every command the drill sent over Zenoh was accepted;
* ``topology``: after the last command, the published topology has exactly ``edges`` and ``pinned``.

Errors name the file and the field (``drill[3].expect[1].max_m: ...``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = ["DEFAULT_MATRIX", "Action", "Drill", "Expectation", "Matrix", "MatrixError", "load_matrix",
           "parse_matrix"]

DEFAULT_MATRIX = Path(__file__).with_name("default.toml")

_Strict = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
Sysid = Annotated[int, Field(ge=1, le=254)]
Seconds = Annotated[float, Field(ge=0.0, le=3600.0)]
Selection = Literal["followers", "others", "targets", "all"] | list[Sysid]


class MatrixError(ValueError):
    """A matrix file that cannot be used; the message names the file and the field."""


# ------------------------------------------------------------------------------------- actions
class _Act(BaseModel):
    model_config = _Strict
    at_s: Seconds = Field(description="when, s after the drill's start")


class CutAction(_Act):
    do: Literal["cut"]
    sysid: Sysid


class RestoreAction(_Act):
    do: Literal["restore"]
    sysid: Sysid


class SetAction(_Act):
    do: Literal["set"]
    sysid: Sysid
    name: str = Field(min_length=1, max_length=16, pattern=r"^[A-Z0-9_]+$")
    value: float


class FaultAction(_Act):
    """A multiplicative actuator fault (eq. 7): constant ``mu`` on both channels, or ``failure``."""

    do: Literal["fault"]
    sysid: Sysid
    mu: float | None = Field(None, ge=0.0, le=1.0, description="fault rate, 0..1")
    failure: bool = False

    @model_validator(mode="after")
    def _one(self) -> FaultAction:
        if (self.mu is None) == (not self.failure):
            raise ValueError("give either mu or failure = true")
        return self


class PushAction(_Act):
    do: Literal["push"]
    sysid: Sysid
    north_m: float = Field(0.0, ge=-5000.0, le=5000.0)
    east_m: float = Field(0.0, ge=-5000.0, le=5000.0)


class StallAction(_Act):
    do: Literal["stall"]
    process: Literal["gcs", "fleet"]
    duration_s: float = Field(gt=0.0, le=60.0)


class ModeAction(_Act):
    do: Literal["mode"]
    sysid: Sysid
    mode: Literal["LOITER", "RTL", "MANUAL", "GUIDED"]


class IsolateAction(_Act):
    do: Literal["isolate"]
    sysid: Sysid


class RejoinAction(_Act):
    do: Literal["rejoin"]
    sysid: Sysid


class TopologyAction(_Act):
    do: Literal["set_topology"]
    edges: list[tuple[Sysid, Sysid]] = Field(min_length=1)
    pinned: list[Sysid] = Field(min_length=1)


Action = Annotated[CutAction | RestoreAction | SetAction | FaultAction | PushAction | StallAction
                   | ModeAction | IsolateAction | RejoinAction | TopologyAction, Field(discriminator="do")]

#: Actions that are commands over Zenoh (their replies are what ``command_ok`` judges).
COMMAND_ACTIONS = ("isolate", "rejoin", "set_topology")


# -------------------------------------------------------------------------------- expectations
class _Exp(BaseModel):
    model_config = _Strict
    why: str | None = Field(None, max_length=500, description="the bound's justification (for the report)")


class _Window(_Exp):
    from_s: Seconds = 0.0
    to_s: Seconds | None = Field(None, description="default: the end of the observation")

    @model_validator(mode="after")
    def _order(self) -> _Window:
        if self.to_s is not None and self.to_s < self.from_s:
            raise ValueError(f"to_s ({self.to_s:g}) is before from_s ({self.from_s:g})")
        return self


class DecisionOccurs(_Window):
    type: Literal["decision_occurs"]
    kind: str = Field(min_length=1, max_length=64)
    sysid: Sysid | None = None


class DecisionAbsent(_Window):
    type: Literal["decision_absent"]
    kind: str = Field(min_length=1, max_length=64)
    sysid: Sysid | None = None


class ErrorMax(_Window):
    type: Literal["error_max"]
    sysids: Selection = "others"
    max_m: float = Field(gt=0.0, le=10_000.0)


class Recovery(_Exp):
    type: Literal["recovery"]
    sysids: Selection = "followers"
    within_m: float = Field(gt=0.0, le=10_000.0)
    from_s: Seconds = 0.0
    by_s: Seconds
    hold_s: float = Field(3.0, ge=0.0, le=600.0)

    @model_validator(mode="after")
    def _order(self) -> Recovery:
        if self.by_s < self.from_s:
            raise ValueError(f"by_s ({self.by_s:g}) is before from_s ({self.from_s:g})")
        return self


class FinalMode(_Exp):
    type: Literal["final_mode"]
    sysids: Selection = "all"
    mode: str = Field(min_length=1, max_length=32)
    from_s: Seconds = 0.0
    hold_s: float = Field(3.0, ge=0.0, le=600.0)


class ModeAbsent(_Window):
    type: Literal["mode_absent"]
    sysids: Selection = "all"
    mode: str = Field(min_length=1, max_length=32)


class StatusAbsent(_Window):
    type: Literal["status_absent"]
    sysids: Selection = "all"
    status: list[Literal["active", "lost", "isolated", "rejoining", "parked"]] = Field(min_length=1)


class CommandOk(_Exp):
    type: Literal["command_ok"]


class TopologyIs(_Exp):
    type: Literal["topology"]
    edges: list[tuple[Sysid, Sysid]]
    pinned: list[Sysid]


Expectation = Annotated[DecisionOccurs | DecisionAbsent | ErrorMax | Recovery | FinalMode | ModeAbsent
                        | StatusAbsent | CommandOk | TopologyIs, Field(discriminator="type")]


# ------------------------------------------------------------------------------------ drills
class Defaults(BaseModel):
    model_config = _Strict
    vehicles: int = Field(5, ge=2, le=20, description="fleet size (leader 1, followers 2..N)")
    settle_m: float = Field(3.0, gt=0.0, le=100.0, description="converged: followers within this, m")
    settle_hold_s: float = Field(2.0, ge=0.0, le=60.0, description="... for this long, s")
    settle_timeout_s: float = Field(40.0, gt=0.0, le=600.0, description="give up settling after, s")
    horizon_s: float = Field(30.0, gt=0.0, le=600.0, description="longest observation after t = 0, s")
    serve_args: list[str] = Field(default_factory=list, max_length=64, description="extra gcs serve options")


class Drill(BaseModel):
    model_config = _Strict
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = Field("", max_length=1000)
    vehicles: int | None = Field(None, ge=2, le=20)
    settle_m: float | None = Field(None, gt=0.0, le=100.0)
    settle_hold_s: float | None = Field(None, ge=0.0, le=60.0)
    settle_timeout_s: float | None = Field(None, gt=0.0, le=600.0)
    horizon_s: float | None = Field(None, gt=0.0, le=600.0)
    serve_args: list[str] | None = Field(None, max_length=64)
    actions: list[Action] = Field(min_length=1, max_length=64)
    expect: list[Expectation] = Field(min_length=1, max_length=64)

    def resolved(self, d: Defaults) -> Drill:
        """This drill with every unset setting taken from ``d``."""
        upd = {k: getattr(d, k) for k in Defaults.model_fields if getattr(self, k) is None}
        return self.model_copy(update=upd)

    @property
    def leader(self) -> int:
        return 1

    @property
    def sysids(self) -> tuple[int, ...]:
        return tuple(range(1, int(self.vehicles or 5) + 1))

    @property
    def followers(self) -> tuple[int, ...]:
        return self.sysids[1:]

    @property
    def targets(self) -> tuple[int, ...]:
        """The vehicles the drill's actions name (sorted)."""
        out: set[int] = set()
        for a in self.actions:
            s = getattr(a, "sysid", None)
            if s is not None:
                out.add(int(s))
        return tuple(sorted(out))

    def select(self, sel: Any) -> tuple[int, ...]:
        """The sysids a ``sysids`` selection names."""
        if isinstance(sel, list):
            return tuple(sel)
        return {"followers": self.followers, "all": self.sysids, "targets": self.targets,
                "others": tuple(s for s in self.followers if s not in self.targets)}[sel]

    @property
    def last_action_s(self) -> float:
        return max(a.at_s + float(getattr(a, "duration_s", 0.0)) for a in self.actions)

    @model_validator(mode="after")
    def _consistent(self) -> Drill:
        n = self.vehicles
        if n is not None:
            for i, a in enumerate(self.actions):
                s = getattr(a, "sysid", None)
                if s is not None and s > n:
                    raise ValueError(f"actions[{i}].sysid {s} is not a vehicle of a {n}-vehicle fleet")
        if self.horizon_s is not None and self.last_action_s > self.horizon_s:
            raise ValueError(f"horizon_s ({self.horizon_s:g}) ends before the last action "
                             f"({self.last_action_s:g} s)")
        return self


class Matrix(BaseModel):
    model_config = _Strict
    defaults: Defaults = Field(default_factory=lambda: Defaults.model_validate({}))
    drill: list[Drill] = Field(min_length=1, max_length=200)

    @model_validator(mode="after")
    def _unique(self) -> Matrix:
        seen: set[str] = set()
        for i, d in enumerate(self.drill):
            if d.name in seen:
                raise ValueError(f"drill[{i}].name {d.name!r} is used twice")
            seen.add(d.name)
        return self

    def drills(self, only: list[str] | None = None) -> list[Drill]:
        """The drills with the defaults filled in (``only``: these names, in matrix order)."""
        out = [d.resolved(self.defaults) for d in self.drill]
        for d in out:
            _check_resolved(d)
        if only:
            names = {d.name for d in out}
            unknown = [n for n in only if n not in names]
            if unknown:
                raise MatrixError(f"--only: no drill named {', '.join(map(repr, unknown))} "
                                  f"(drills: {', '.join(sorted(names))})")
            out = [d for d in out if d.name in only]
        return out


def _check_resolved(d: Drill) -> None:
    n = int(d.vehicles or 5)
    for i, a in enumerate(d.actions):
        s = getattr(a, "sysid", None)
        if s is not None and s > n:
            raise MatrixError(f"drill {d.name!r}: actions[{i}].sysid {s} is not a vehicle of a "
                              f"{n}-vehicle fleet")
    horizon = float(d.horizon_s or 0.0)
    if d.last_action_s > horizon:
        raise MatrixError(f"drill {d.name!r}: horizon_s ({horizon:g}) ends before the last action "
                          f"({d.last_action_s:g} s)")
    for i, e in enumerate(d.expect):
        to_s = getattr(e, "to_s", None)
        if isinstance(e, Recovery):
            to_s = e.by_s + e.hold_s
        if to_s is not None and to_s > horizon + 1e-9:
            raise MatrixError(f"drill {d.name!r}: expect[{i}] ({e.type}) is decided at {to_s:g} s, after "
                              f"horizon_s ({horizon:g} s)")


def _loc(loc: tuple[Any, ...]) -> str:
    """``('drill', 3, 'expect', 1, 'error_max', 'max_m')`` -> ``drill[3].expect[1].max_m``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _TAGS:  # the discriminated union's tag says nothing the reader does not know
            continue
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


_TAGS = {"cut", "restore", "set", "fault", "push", "stall", "mode", "isolate", "rejoin", "set_topology",
         "decision_occurs", "decision_absent", "error_max", "recovery", "final_mode", "mode_absent",
         "status_absent",
         "command_ok", "topology"}


def parse_matrix(raw: dict[str, Any], source: str = "matrix") -> Matrix:
    """A validated matrix; MatrixError naming ``source`` and the first bad field otherwise."""
    try:
        return Matrix.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors()[0]
        msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
        if e.get("type") == "extra_forbidden":
            msg = "unknown field"
        raise MatrixError(f"{source}: {_loc(tuple(e.get('loc', ())))}: {msg}") from None


def load_matrix(path: str | Path | None = None) -> Matrix:
    """Read and validate a matrix file (default: the shipped ``default.toml``)."""
    p = Path(path) if path is not None else DEFAULT_MATRIX
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise MatrixError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise MatrixError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise MatrixError(f"{p}: not UTF-8 text") from None
    return parse_matrix(raw, str(p))
