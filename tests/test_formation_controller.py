"""The live formation controller (gcs.control.formation) and its setpoint map (gcs.control.setpoint).

* the output map of (38) is the double-integrator reading, and it inverts;
* with a vehicle that follows its setpoint exactly, the live controller runs the offline simulator's
  loop: the same errors, step by step;
* with the pure vehicle model of vehicle_sim (nonlinear plant + GUIDED tracking loop, no network), the
  live loop's ACE on the live_transient scenario is within 2 % of the offline ACE.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control import ace as ace_mod
from gcs.control import model
from gcs.control.checks import DimensionError
from gcs.control.design.design_cache import default_design
from gcs.control.design.regulator import leader_reference
from gcs.control.formation import FormationController, circle_through
from gcs.control.model import Plant
from gcs.control.setpoint import OutputMap
from gcs.offline import simulator
from gcs.scenario import runs
from gcs.scenario.config import ScenarioConfig, shipped_scenario


def test_output_map_of_model_38_is_two_double_integrators() -> None:
    om = OutputMap.from_plant(model.paper_plant())
    x = np.array([3.0, -4.0, 7.0, 2.0])  # [n, e, v, psi_V]
    u = np.array([20.0, 0.3])  # [P, beta]
    np.testing.assert_allclose(om.position(x), [3.0, -4.0])
    np.testing.assert_allclose(om.velocity(x), [7.0, 3.1416 * 2.0])
    np.testing.assert_allclose(om.acceleration(x, u), [0.1 * 20.0, 3.1416 * (0.3 + 0.0101 * 7.0)])
    np.testing.assert_allclose(om.state(om.position(x), om.velocity(x)), x, atol=1e-12)
    np.testing.assert_allclose(om.input_for(x, om.acceleration(x, u)), u, atol=1e-12)


def test_output_map_refuses_a_plant_whose_input_moves_the_position() -> None:
    p = model.paper_plant()
    b = np.array(p.B)
    b[0, 0] = 1.0
    with pytest.raises(DimensionError, match="C B must be 0"):
        OutputMap.from_plant(Plant(p.A, b, p.C, p.D))


def test_circle_through_puts_the_leader_on_the_circle_moving_along_it() -> None:
    omega, radius = math.pi / 20, 200.0
    centre, v0 = circle_through([0.0, 0.0], [0.0, 31.4], radius)  # heading east
    np.testing.assert_allclose(centre, [-200.0, 0.0])
    np.testing.assert_allclose(v0, [200.0, 0.0])
    a1 = model.exosystem(omega)
    for vel in ([25.0, -10.0], [-3.0, -30.0], [31.0, 1.0]):
        c, r = circle_through([12.0, -7.0], vel, radius)
        np.testing.assert_allclose(np.linalg.norm(r), radius)
        np.testing.assert_allclose(c + r, [12.0, -7.0])
        v_circle = a1 @ r
        cos = v_circle @ np.array(vel) / (np.linalg.norm(v_circle) * np.linalg.norm(vel))
        assert cos == pytest.approx(1.0, abs=1e-12)


def _controller(cfg: ScenarioConfig, dt: float, mode: str = "reference") -> FormationController:
    plant = model.paper_plant()
    design, obs = default_design()
    ref = leader_reference(plant, cfg.control.omega_rad_s)
    sched = runs.scenario_schedule(cfg)
    return FormationController(
        plant, K=design.K, L=obs.L, X=ref.X, U=ref.U, A1=model.exosystem(cfg.control.omega_rad_s),
        h=runs.formation_vectors(cfg), H=sched.topology_at(0.0).H(), dt_s=dt,
        setpoint_mode=mode,  # type: ignore[arg-type]
    )


def _scenario(dt: float) -> ScenarioConfig:
    base = shipped_scenario("live_transient")
    return base.model_copy(update={"sim": base.sim.model_copy(update={"dt_s": dt})})


def test_with_an_exact_tracker_the_live_loop_is_the_offline_loop() -> None:
    """A vehicle that is exactly where its setpoint says: the live controller's errors equal the offline
    simulator's, tick by tick (same observers, law, graph switch and zero-order hold)."""
    dt = 0.02
    cfg = _scenario(dt)
    off = simulator.simulate([runs.prepare_run(cfg, cfg.methods[0])])
    ctl = _controller(cfg, dt)
    om = ctl.out
    x0 = off.x[0, 0]  # (V, 4) initial states
    ctl.start(om.position(x0), om.velocity(x0), off.ref[0, 0])
    sched = runs.scenario_schedule(cfg)
    steps = off.t.shape[0] - 1
    errs = np.empty((steps, x0.shape[0], 2))
    pos = om.position(x0)
    for k in range(steps):
        ctl.set_graph(sched.topology_at(k * dt).H())
        out = ctl.step(pos, np.ones(x0.shape[0], bool))
        errs[k] = out.error
        nxt = ctl.xref  # the exact tracker: the vehicles are on their reference models
        pos = om.position(nxt)
    worst = float(np.max(np.abs(errs - off.err[:steps, 0])))
    assert worst < 2e-4, f"live loop departs from the offline loop by {worst:.2e} m"
    assert float(np.max(np.abs(off.err[:, 0]))) >= 5.0  # the transient is there to be compared
    print(f"live vs offline, exact tracker: max |error difference| {worst:.2e} m")


@pytest.mark.parametrize(("mode", "rel"), [("reference", 0.01), ("estimate", 0.03)])
def test_live_loop_with_the_vehicle_model_matches_offline_ace(mode: str, rel: float) -> None:
    """The nonlinear vehicle model with its GUIDED tracking loop, fed the setpoints at 50 Hz (vehicle
    physics at 100 Hz), on live_transient: ACE within 1 % of the offline ACE with the reference-model
    setpoints (3 % when the setpoint is the estimate)."""
    from vehicle_sim.model.dynamics import PlaneState
    from vehicle_sim.model.vehicle import Setpoint, SimVehicle

    dt = 0.02
    cfg = shipped_scenario("live_transient")
    off_row = simulator.simulate([runs.prepare_run(cfg, cfg.methods[0])]).row(0)
    ctl = _controller(cfg, dt, mode)
    h = runs.formation_vectors(cfg)
    e0 = np.asarray(cfg.formation.initial_error[:2])
    R, V0 = cfg.control.radius_m, 10.0 * math.pi
    planes = []
    for i in range(h.shape[0] + 1):
        p = np.array([R, 0.0]) + (h[i - 1, :2] + e0 if i else 0.0)
        v = SimVehicle(i + 1, initial=PlaneState(float(p[0]), float(p[1]), 100.0, V0, -math.pi / 2))
        planes.append(v)

    def measure() -> tuple[np.ndarray, np.ndarray]:
        pos = np.array([[v.state.north_m, v.state.east_m] for v in planes])
        vel = np.array([[v.state.speed_mps * math.cos(v.state.psi_v_rad),
                         -v.state.speed_mps * math.sin(v.state.psi_v_rad)] for v in planes])
        return pos, vel

    pos, vel = measure()
    ctl.start(pos, vel, np.array([R, 0.0]))
    sched = runs.scenario_schedule(cfg)
    steps = round(cfg.sim.duration_s / dt)
    t = np.arange(steps) * dt
    errs = np.empty((steps, len(planes), 2))
    for k in range(steps):
        ctl.set_graph(sched.topology_at(k * dt).H())
        pos, _ = measure()
        out = ctl.step(pos, np.ones(len(planes), bool))
        errs[k] = out.error
        for i, v in enumerate(planes):
            (pn, pe), (vn, ve), (an, ae) = (map(float, a[i]) for a in (out.sp_pos, out.sp_vel, out.sp_acc))
            sp = Setpoint((pn, pe, -100.0), (vn, ve, 0.0), (an, ae, 0.0))
            assert v.on_setpoint(sp, k * dt)
        for j in (1, 2):
            for v in planes:
                v.step(k * dt + j * 0.01, 0.01)
    live_ace = float(ace_mod.ace_value(ace_mod.l2_entries(t, errs, cfg.sim.window_s)))
    assert live_ace == pytest.approx(off_row["ace"], rel=rel), (live_ace, off_row["ace"])
    print(f"{mode}: live ACE {live_ace:.3f}, offline {off_row['ace']:.3f}")
    assert float(np.max(np.abs(errs[-50:]))) < 0.05  # converged on the circle
