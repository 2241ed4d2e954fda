"""Horizontal-plane point-mass model of a fixed-wing UAV: the paper's eq. (2) (pure numpy).

State in the paper's coordinates ``[x, z, v, psi_V]`` with the project frame convention of
:mod:`protocol.mavlink`: ``x = north``, ``z = east``, ``psi_V = -yaw`` (counter-clockwise positive).
Input ``u = [P, beta_B]``: thrust P (N) along the velocity and sideslip angle beta_B (rad).

Equations (eq. 2 with y = 0, constant mass, level flight at a fixed altitude)::

    m v'        = P - X(V, beta)                    X = c_D V|V| + c_beta beta^2
    -m V psi_V' = -P beta + Z_B,   Z_B = -Y_beta beta  =>  psi_V' = (P + Y_beta) beta / (m V)
    x'          = V cos(psi_V)
    z'          = -V sin(psi_V)

Aerodynamic closure (eq. 2 leaves X and Z_B open):

* Drag ``c_D = P0 / V0^2`` so that ``(V0, P0, beta = 0)`` is an equilibrium: with the paper's operating
  point V0 = 10*pi m/s and P0 = 10 N, ``c_D = 0.01013 kg/m`` (the 0.0101 that appears in (38)).
  ``c_beta`` (N/rad^2) is an optional sideslip drag, 0 by default.
* Side force ``Z_B = -Y_beta beta``, ``Y_beta = 90 N/rad``: the lateral acceleration is
  ``a_lat = (P + Y_beta) beta / m`` = 10 m/s^2 per rad at P0. The paper's leader circle (R = 200 m at
  V0 = 10*pi m/s, a_lat = V0^2 / R = 4.93 m/s^2) then needs ``beta = m V0^2 / (R (P0 + Y_beta))
  = 0.49 rad``, inside the +-1 rad saturation of Table 2 with margin for feedback, and the largest
  turn (beta = 1 rad, about 1 g) has a radius of 99 m at V0. (Linearized (38) has B[3,1] = 1, which
  would mean ``P0 + Y_beta = m V0 = 314 N``; that plane turns the 200 m circle with beta = 0.16 rad.)
* Altitude is held (no vertical dynamics): ``alt_m`` is constant.
* Speed guard: the heading equation divides by ``max(V, min_speed_guard_mps)`` (1 m/s) and the
  speed is kept >= 0 after every step. There is no stall model (lift is not modelled: mg is balanced
  by the wing in eq. 2's second row); ``stall_speed_mps`` = 12 m/s is reported for telemetry/the
  autopilot's AIRSPEED_MIN, and below it the vehicle is "stalled" only by flag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ActuatorCommand",
    "AirframeParams",
    "PlaneState",
    "analytic_jacobians",
    "derivatives",
    "linearize",
    "make_command",
    "make_state",
    "psi_rate_scalar",
    "rk4_scalar",
    "step",
]

Vec = NDArray[np.float64]


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class AirframeParams:
    """Point-mass airframe. Defaults: the paper's operating point (10 kg, 10*pi m/s, 10 N)."""

    mass_kg: float = 10.0
    cruise_speed_mps: float = 10.0 * math.pi
    cruise_thrust_n: float = 10.0
    #: Y_beta: side force per rad of sideslip, Z_B = -Y_beta * beta (N/rad).
    side_force_n_per_rad: float = 90.0
    #: Optional sideslip drag X_beta = c_beta * beta^2 (N/rad^2).
    sideslip_drag_n_per_rad2: float = 0.0
    #: Largest thrust the engine gives (N): 100 % throttle.
    thrust_max_n: float = 45.0
    #: Informational stall speed (m/s); no lift model, see module doc.
    stall_speed_mps: float = 12.0
    #: Floor of V in the heading equation (m/s): no division by ~0.
    min_speed_guard_mps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "cruise_speed_mps", "cruise_thrust_n", "thrust_max_n", "min_speed_guard_mps"):
            v = getattr(self, name)
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"AirframeParams.{name} must be > 0, got {v}")
        if self.side_force_n_per_rad < 0.0 or self.sideslip_drag_n_per_rad2 < 0.0:
            raise ValueError("side force and sideslip drag coefficients must be >= 0")

    @property
    def drag_coeff_kg_per_m(self) -> float:
        """c_D = P0 / V0^2 (N s^2/m^2): X = c_D V^2 balances P0 at V0."""
        return self.cruise_thrust_n / self.cruise_speed_mps**2

    def drag_n(self, speed_mps: float, beta_rad: float = 0.0) -> float:
        """Drag X(V, beta) (N)."""
        cd = self.drag_coeff_kg_per_m
        return cd * speed_mps * abs(speed_mps) + self.sideslip_drag_n_per_rad2 * beta_rad**2

    def equilibrium_speed_mps(self, thrust_n: float) -> float:
        """Straight-flight speed for a constant thrust (beta = 0): sqrt(P / c_D)."""
        return math.sqrt(max(thrust_n, 0.0) / self.drag_coeff_kg_per_m)

    def turn_beta_rad(self, speed_mps: float, radius_m: float, thrust_n: float | None = None) -> float:
        """Sideslip for a steady turn of ``radius_m`` at ``speed_mps`` (positive = left turn, psi_V')."""
        p = self.drag_n(speed_mps) if thrust_n is None else thrust_n
        return self.mass_kg * speed_mps**2 / (radius_m * (p + self.side_force_n_per_rad))


@dataclass(frozen=True)
class ActuatorCommand:
    """The paper's input u = [P, beta_B]: thrust (N) and sideslip (rad)."""

    thrust_n: float
    beta_rad: float

    def as_array(self) -> Vec:
        return np.array([self.thrust_n, self.beta_rad], dtype=float)

    @staticmethod
    def from_array(u: NDArray[np.float64] | list[float] | tuple[float, float]) -> ActuatorCommand:
        a = np.asarray(u, dtype=float).reshape(2)
        return ActuatorCommand(float(a[0]), float(a[1]))


@dataclass(frozen=True)
class PlaneState:
    """Vehicle state: NED position (north, east; alt = -down, m), airspeed V (m/s), psi_V (rad).

    ``psi_v_rad`` is the paper's flight-path heading angle (project convention: ``psi_V = -yaw``,
    counter-clockwise positive); no wind, so airspeed = groundspeed and the course is the heading.
    """

    north_m: float
    east_m: float
    alt_m: float
    speed_mps: float
    psi_v_rad: float

    @property
    def x_m(self) -> float:
        """The paper's x (= north)."""
        return self.north_m

    @property
    def z_m(self) -> float:
        """The paper's z (= east)."""
        return self.east_m

    @property
    def yaw_ned_rad(self) -> float:
        """NED heading of the velocity, clockwise from north, wrapped to [-pi, pi)."""
        return _wrap_pi(-self.psi_v_rad)

    @property
    def heading_deg(self) -> float:
        """Heading 0..360 deg (VFR_HUD convention)."""
        return math.degrees(self.yaw_ned_rad) % 360.0

    @property
    def vel_ned_mps(self) -> tuple[float, float, float]:
        """(v_north, v_east, v_down) = (V cos psi_V, -V sin psi_V, 0)."""
        return (self.speed_mps * math.cos(self.psi_v_rad), -self.speed_mps * math.sin(self.psi_v_rad), 0.0)

    @property
    def pos_ned_m(self) -> tuple[float, float, float]:
        return (self.north_m, self.east_m, -self.alt_m)

    def as_array(self) -> Vec:
        """The paper's state vector [x, z, v, psi_V]."""
        return np.array([self.north_m, self.east_m, self.speed_mps, self.psi_v_rad], dtype=float)

    @staticmethod
    def from_array(x: NDArray[np.float64] | list[float], alt_m: float = 0.0) -> PlaneState:
        a = np.asarray(x, dtype=float).reshape(4)
        return PlaneState(float(a[0]), float(a[1]), float(alt_m), float(a[2]), float(a[3]))

    @staticmethod
    def from_ned(
        north_m: float, east_m: float, alt_m: float, speed_mps: float, yaw_ned_rad: float
    ) -> PlaneState:
        return PlaneState(north_m, east_m, alt_m, speed_mps, _wrap_pi(-yaw_ned_rad))


#: The default airframe (module-level singleton for argument defaults).
DEFAULT_AIRFRAME = AirframeParams()

_new = object.__new__


def make_state(north_m: float, east_m: float, alt_m: float, speed_mps: float, psi_v_rad: float) -> PlaneState:
    """``PlaneState(...)`` without the frozen dataclass ``__init__`` (five ``object.__setattr__`` calls:
    a third of the constructor's cost on the per-step hot path); the same, still frozen, object."""
    s: PlaneState = _new(PlaneState)
    d = s.__dict__
    d["north_m"] = north_m
    d["east_m"] = east_m
    d["alt_m"] = alt_m
    d["speed_mps"] = speed_mps
    d["psi_v_rad"] = psi_v_rad
    return s


def make_command(thrust_n: float, beta_rad: float) -> ActuatorCommand:
    """``ActuatorCommand(thrust_n, beta_rad)`` without the frozen ``__init__`` (see :func:`make_state`)."""
    c: ActuatorCommand = _new(ActuatorCommand)
    d = c.__dict__
    d["thrust_n"] = thrust_n
    d["beta_rad"] = beta_rad
    return c


def _f(x: Vec, u: Vec, p: AirframeParams) -> Vec:
    v = x[2]
    psi = x[3]
    thrust, beta = u[0], u[1]
    v_guard = max(abs(v), p.min_speed_guard_mps)
    drag = p.drag_coeff_kg_per_m * v * abs(v) + p.sideslip_drag_n_per_rad2 * beta * beta
    return np.array(
        [
            v * math.cos(psi),
            -v * math.sin(psi),
            (thrust - drag) / p.mass_kg,
            (thrust + p.side_force_n_per_rad) * beta / (p.mass_kg * v_guard),
        ]
    )


def derivatives(state: PlaneState, cmd: ActuatorCommand, params: AirframeParams = AirframeParams()) -> Vec:
    """d/dt [x, z, v, psi_V] of eq. (2) (m/s, m/s, m/s^2, rad/s)."""
    return _f(state.as_array(), cmd.as_array(), params)


def _coeffs(p: AirframeParams) -> tuple[float, float, float, float, float]:
    """(c_D, c_beta, m, Y_beta, V guard) as plain floats, cached per airframe."""
    c = p.__dict__.get("_coeffs_cache")
    if c is None:
        c = (p.drag_coeff_kg_per_m, p.sideslip_drag_n_per_rad2, p.mass_kg, p.side_force_n_per_rad,
             p.min_speed_guard_mps)
        object.__setattr__(p, "_coeffs_cache", c)
    return c


def rk4_scalar(
    north: float, east: float, v: float, psi: float, thrust: float, beta: float, dt_s: float,
    params: AirframeParams = DEFAULT_AIRFRAME,
) -> tuple[float, float, float, float]:
    """One classic RK4 step of eq. (2) in plain floats: (x, z, v, psi_V) -> (x, z, max(v, 0), wrap(psi_V)).

    The arithmetic of :func:`step` without the dataclass/array round trips (the hot path of the fleet);
    ``abs``/``max`` as conditional expressions (same values, NaN included; a builtin call each cost
    about a tenth of this function).
    """
    cd, cb, m, yb, guard = _coeffs(params)
    side = (thrust + yb) * beta / m
    along = thrust - cb * beta * beta
    cos, sin = math.cos, math.sin
    # k1
    v1, p1 = v, psi
    a1 = v1 if v1 >= 0.0 else -v1
    dv1 = (along - cd * v1 * a1) / m
    dp1 = side / (guard if guard > a1 else a1)
    # k2
    v2 = v + 0.5 * dt_s * dv1
    p2 = psi + 0.5 * dt_s * dp1
    a2 = v2 if v2 >= 0.0 else -v2
    dv2 = (along - cd * v2 * a2) / m
    dp2 = side / (guard if guard > a2 else a2)
    # k3
    v3 = v + 0.5 * dt_s * dv2
    p3 = psi + 0.5 * dt_s * dp2
    a3 = v3 if v3 >= 0.0 else -v3
    dv3 = (along - cd * v3 * a3) / m
    dp3 = side / (guard if guard > a3 else a3)
    # k4
    v4 = v + dt_s * dv3
    p4 = psi + dt_s * dp3
    a4 = v4 if v4 >= 0.0 else -v4
    dv4 = (along - cd * v4 * a4) / m
    dp4 = side / (guard if guard > a4 else a4)
    h6 = dt_s / 6.0
    dn = v1 * cos(p1) + 2.0 * v2 * cos(p2) + 2.0 * v3 * cos(p3) + v4 * cos(p4)
    de = -(v1 * sin(p1) + 2.0 * v2 * sin(p2) + 2.0 * v3 * sin(p3) + v4 * sin(p4))
    vn = v + h6 * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4)
    pn = psi + h6 * (dp1 + 2.0 * dp2 + 2.0 * dp3 + dp4)
    return (north + h6 * dn, east + h6 * de, vn if vn > 0.0 else 0.0,
            (pn + math.pi) % (2.0 * math.pi) - math.pi)


def psi_rate_scalar(v: float, thrust: float, beta: float, params: AirframeParams = DEFAULT_AIRFRAME) -> float:
    """psi_V' of eq. (2) (rad/s) in plain floats (the 4th component of :func:`derivatives`)."""
    _cd, _cb, m, yb, guard = _coeffs(params)
    return (thrust + yb) * beta / (m * max(abs(v), guard))


def step(
    state: PlaneState, cmd: ActuatorCommand, dt_s: float, params: AirframeParams = AirframeParams()
) -> PlaneState:
    """Advance ``dt_s`` seconds with a constant command (classic RK4); speed kept >= 0, psi_V wrapped."""
    if dt_s < 0.0 or not math.isfinite(dt_s):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
    if dt_s == 0.0:
        return state
    n, e, v, psi = rk4_scalar(state.north_m, state.east_m, state.speed_mps, state.psi_v_rad,
                              float(cmd.thrust_n), float(cmd.beta_rad), dt_s, params)
    return make_state(n, e, state.alt_m, v, psi)


def linearize(
    params: AirframeParams, state: PlaneState, cmd: ActuatorCommand, eps: float = 1e-6
) -> tuple[Vec, Vec]:
    """(A, B) at (state, cmd) by central differences, in the paper's [x, z, v, psi_V] and [P, beta]."""
    x0 = state.as_array()
    u0 = cmd.as_array()
    a = np.zeros((4, 4))
    b = np.zeros((4, 2))
    for j in range(4):
        h = eps * max(1.0, abs(x0[j]))
        dx = np.zeros(4)
        dx[j] = h
        a[:, j] = (_f(x0 + dx, u0, params) - _f(x0 - dx, u0, params)) / (2.0 * h)
    for j in range(2):
        h = eps * max(1.0, abs(u0[j]))
        du = np.zeros(2)
        du[j] = h
        b[:, j] = (_f(x0, u0 + du, params) - _f(x0, u0 - du, params)) / (2.0 * h)
    return a, b


def analytic_jacobians(params: AirframeParams, state: PlaneState, cmd: ActuatorCommand) -> tuple[Vec, Vec]:
    """Closed-form (A, B) of this model (eq. 3 with the drag and side-force closure), for V > guard."""
    m = params.mass_kg
    v, psi = state.speed_mps, state.psi_v_rad
    p, beta = cmd.thrust_n, cmd.beta_rad
    cd = params.drag_coeff_kg_per_m
    yb = params.side_force_n_per_rad
    a = np.array(
        [
            [0.0, 0.0, math.cos(psi), -v * math.sin(psi)],
            [0.0, 0.0, -math.sin(psi), -v * math.cos(psi)],
            [0.0, 0.0, -2.0 * cd * abs(v) / m, 0.0],
            [0.0, 0.0, -(p + yb) * beta / (m * v * v), 0.0],
        ]
    )
    b = np.array(
        [
            [0.0, 0.0],
            [0.0, 0.0],
            [1.0 / m, -2.0 * params.sideslip_drag_n_per_rad2 * beta / m],
            [beta / (m * v), (p + yb) / (m * v)],
        ]
    )
    return a, b
