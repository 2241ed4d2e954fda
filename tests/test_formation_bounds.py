"""Bounded commands (issue 13 item 7): a pushed follower through the live service's FormationLoop.

The loop runs over VehicleViews fed crafted samples from stand-in trackers (tests/formation_bounds_support:
no sockets, the same FormationLoop.tick the service runs). A follower is moved 50 m at t = 5 s: its
neighbours' setpoints must respond (the observers read the measurement), and no setpoint may carry an
acceleration outside the vehicles' envelope (gcs.control.setpoint.AccelLimits).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control.setpoint import AccelLimits
from gcs.service.config import ControlSection, build_serve_config
from gcs.service.formation_loop import Setpoint
from tests.formation_bounds_support import DT, along_across, fly

LIM = AccelLimits()
PUSH_S, SECONDS = 5.0, 25.0
NEIGHBOURS = (2, 4, 5)


@pytest.fixture(scope="module")
def runs() -> tuple:
    return fly(SECONDS), fly(SECONDS, push_at_s=PUSH_S)


def test_the_neighbours_setpoints_respond_to_a_push(runs: tuple) -> None:
    base, push = runs
    k0 = round(PUSH_S / DT)
    for s in NEIGHBOURS:
        moved = max(math.dist(push.setpoints[k][s].pos_ned_m, base.setpoints[k][s].pos_ned_m)
                    for k in range(k0, k0 + round(1.0 / DT)))
        print(f"sysid {s}: setpoint moved {moved:.2f} m within 1 s of the push")
        assert moved > 0.3
    before = max(math.dist(push.setpoints[k][s].pos_ned_m, base.setpoints[k][s].pos_ned_m)
                 for k in range(k0) for s in NEIGHBOURS)
    assert before == 0.0


def test_no_setpoint_leaves_the_envelope_and_the_formation_recovers(runs: tuple) -> None:
    _, push = runs
    worst_along, worst_across = 0.0, 0.0
    for by in push.setpoints:
        for sp in by.values():
            a, c = along_across(sp)
            assert -LIM.braking_mps2 - 1e-9 <= a <= LIM.forward_mps2 + 1e-9
            assert abs(c) <= LIM.lateral_mps2 + 1e-9
            worst_along, worst_across = max(worst_along, abs(a)), max(worst_across, abs(c))
    err = np.hypot(push.errors[..., 0], push.errors[..., 1])
    dragged = float(err[:, [s - 1 for s in NEIGHBOURS]].max())
    print(f"peak |along| {worst_along:.2f}, |across| {worst_across:.2f} m/s^2; neighbours dragged "
          f"{dragged:.2f} m; pushed follower at {err[-1, 2]:.2f} m after {SECONDS - PUSH_S:g} s")
    assert err[-1, 2] < 1.0  # the pushed follower is back
    assert err[-1, [s - 1 for s in NEIGHBOURS]].max() < 0.5  # and so are its neighbours


def test_without_the_clamp_the_push_commands_hundreds_of_m_s2() -> None:
    """Why the clamp exists: the law's u unclipped (as the offline simulator) sends the pushed follower
    hundreds of m/s^2 of feedforward and its unpushed neighbours tens."""
    free = fly(6.0, push_at_s=PUSH_S, accel_limits=None)
    peak = {s: max(math.hypot(*by[s].acc_ned_mps2[:2]) for by in free.setpoints) for s in (2, 3)}
    print(f"unclipped: pushed {peak[3]:.0f} m/s^2, neighbour {peak[2]:.0f} m/s^2")
    assert peak[3] > 10 * LIM.lateral_mps2 and peak[2] > 3 * LIM.lateral_mps2


def test_clamp_splits_along_and_across_the_velocity() -> None:
    acc = np.array([[0.0, 20.0], [0.0, -20.0], [20.0, 0.0], [1.0, 2.0], [30.0, 40.0]])
    vel = np.array([[0.0, 30.0], [0.0, 30.0], [0.0, 30.0], [0.0, 30.0], [0.0, 0.0]])
    out, clipped = LIM.clamp(acc, vel)
    np.testing.assert_allclose(out[0], [0.0, 3.5])  # ahead: full thrust less drag
    np.testing.assert_allclose(out[1], [0.0, -1.0])  # behind: idle, drag only
    np.testing.assert_allclose(out[2], [9.81, 0.0])  # across: g tan 45 deg
    np.testing.assert_allclose(out[3], [1.0, 2.0])  # inside: untouched
    assert math.hypot(*out[4]) == pytest.approx(1.0)  # no velocity: the smallest limit in norm
    assert clipped.tolist() == [True, True, True, False, True]
    with pytest.raises(ValueError, match="acceleration limits"):
        AccelLimits(lateral_mps2=0.0)


def test_a_late_setpoint_moves_at_most_max_extrapolation_s() -> None:
    sp = Setpoint(2, (0.0, 0.0, -100.0), (0.0, 30.0, 0.0), (9.81, 0.0, 0.0), 0.0, 10.0, 0.1)
    late = sp.extrapolated(11.0)  # a whole second late
    assert late.pos_ned_m[1] == pytest.approx(3.0) and late.pos_ned_m[0] == pytest.approx(0.5 * 9.81 * 0.01)
    assert late.vel_ned_mps[0] == pytest.approx(0.981) and late.t_mono_s == 11.0
    assert sp.extrapolated(9.0).pos_ned_m == sp.pos_ned_m  # never backwards
    ok = sp.extrapolated(10.02)
    assert ok.pos_ned_m[1] == pytest.approx(0.6)


def test_the_service_config_carries_the_bounds() -> None:
    from gcs.service.runner import LiveService

    cfg = build_serve_config({"control": {"max_lateral_accel_mps2": 5.0, "max_reference_gap": [4.0, 3.0],
                                          "max_extrapolation_s": 0.05},
                              "link": {"listen": "127.0.0.1:0", "forward": None, "tlog_dir": None},
                              "bus": {"enabled": False}, "security": {"event_log": None}})
    svc = LiveService(cfg, say=lambda _s: None)
    assert svc.loop.ctl.accel_limits == AccelLimits(5.0, 3.5, 1.0)
    assert svc.loop.ctl.max_gap == (4.0, 3.0) and svc.loop.max_extrapolation_s == 0.05
    lv = svc.link.views[2].liveness
    assert lv.model is not None and lv.model.cfg.floor_s == 0.12 and lv.model.cfg.ceiling_s == 0.25
    assert ControlSection.model_validate({"accel_limits": False}).limits() is None
    with pytest.raises(ValueError, match="max_reference_gap"):
        ControlSection.model_validate({"max_reference_gap": [0.0, 1.0]})
