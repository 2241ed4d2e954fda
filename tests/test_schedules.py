"""Scenario schedules: faults, saturation, topology switches, link loss and cuts over time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control import topology
from gcs.control.schedules import (
    FaultEvent,
    LinkLoss,
    NodeCut,
    SaturationEvent,
    Schedule,
    ScheduleError,
    TopologySwitch,
    build_schedule,
)
from protocol.faults import NO_FAULT, ActuatorFault, FaultKind


def _sched(**kw: object) -> Schedule:
    return build_schedule(4, topology.full(4), **kw)  # type: ignore[arg-type]


def test_topology_switch_and_link_loss() -> None:
    s = _sched(switches=[TopologySwitch(10.0, topology.line(4))], link_losses=[LinkLoss(15.0, 4)])
    assert s.topology_at(0.0).name == "full"
    assert s.topology_at(9.999).name == "full"
    assert s.topology_at(10.0).name == "line"
    late = s.topology_at(20.0)
    assert 4 in late.isolated and late.active() == (1, 2, 3)
    assert s.removed_at(20.0) == (4,)
    assert s.graph_breakpoints() == (10.0, 15.0)
    visited = s.topologies_visited()
    assert [t.name for t in visited][:2] == ["full", "line"] and len(visited) == 3


def test_cut_persists_across_later_switch() -> None:
    s = _sched(cuts=[NodeCut(5.0, 2)], switches=[TopologySwitch(10.0, topology.line(4))])
    assert 2 in s.topology_at(12.0).isolated
    assert 2 not in s.topology_at(4.0).isolated


def test_faults_and_mu() -> None:
    s = _sched(
        faults=[
            FaultEvent(1, ActuatorFault.sincos(0.9, 20.0, start_s=20.0)),
            FaultEvent(4, ActuatorFault.failure(start_s=20.0)),
        ]
    )
    assert s.faults_at(19.0) == (NO_FAULT,) * 5
    f = s.faults_at(25.0)
    assert f[1].kind == FaultKind.SINCOS and f[4].kind == FaultKind.FAILURE and f[0] == NO_FAULT
    mu = s.mu_at(30.0)
    assert mu.shape == (5, 2)
    assert np.allclose(mu[1], [0.9 * math.sin(math.pi * 1.5) ** 2, 0.9 * math.cos(math.pi * 1.5) ** 2])
    assert np.allclose(mu[4], 1.0)
    assert s.failed_at(30.0) == (4,) and s.failed_at(10.0) == ()
    series = s.mu_series(np.array([0.0, 30.0]))
    assert series.shape == (2, 5, 2) and np.allclose(series[1], mu)


def test_saturation_window() -> None:
    s = _sched(saturations=[SaturationEvent(1, 20.0, 30.0)])
    assert s.saturation_at(10.0)[1] is None
    assert s.saturation_at(20.0)[1] is not None
    assert s.saturation_at(30.0)[1] is None
    assert s.breakpoints() == (20.0, 30.0)


def test_validation() -> None:
    with pytest.raises(ScheduleError, match="follower id 5"):
        _sched(link_losses=[LinkLoss(1.0, 5)])
    with pytest.raises(ScheduleError, match="follower id 0"):
        _sched(cuts=[NodeCut(1.0, 0)])
    with pytest.raises(ScheduleError, match="vehicle id 7"):
        _sched(faults=[FaultEvent(7, ActuatorFault.failure())])
    with pytest.raises(ScheduleError, match="strictly ascending"):
        Schedule(
            4,
            topology.full(4),
            switches=(TopologySwitch(10.0, topology.line(4)), TopologySwitch(5.0, topology.full(4))),
        )
    with pytest.raises(ScheduleError, match="ascending"):
        Schedule(4, topology.full(4), link_losses=(LinkLoss(10.0, 1), LinkLoss(5.0, 2)))
    with pytest.raises(ScheduleError, match="more than one fault"):
        _sched(
            faults=[FaultEvent(1, ActuatorFault.failure()), FaultEvent(1, ActuatorFault.constant(0.1, 0.1))]
        )
    with pytest.raises(ScheduleError, match="followers"):
        _sched(switches=[TopologySwitch(1.0, topology.line(3))])
    with pytest.raises(ScheduleError, match="end_s"):
        SaturationEvent(1, 5.0, 5.0)
    with pytest.raises(ScheduleError, match="time"):
        _sched(link_losses=[LinkLoss(math.nan, 1)])
    # leader faults are allowed
    assert (
        _sched(faults=[FaultEvent(0, ActuatorFault.constant(0.1, 0.1))]).fault_of(0).kind
        == FaultKind.CONSTANT
    )
    with pytest.raises(dataclasses_error()):
        _sched().n_followers = 3  # type: ignore[misc]


def dataclasses_error() -> type[Exception]:
    import dataclasses

    return dataclasses.FrozenInstanceError
