"""Shared pieces of the fleet endpoint tests (tests/test_vehicle_{endpoint,guided,routing}.py): timing
bounds, mode numbers, and small helpers around the fleet fixtures of tests/conftest.py."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from protocol import mavlink as mav
from tests.conftest import FleetProcess, MavClient, control

#: Timing bounds of the loopback tests, with margins for ``pytest -n 2`` on two loaded cores (the
#: measured figures are printed; ``-s`` shows them). A failsafe may never fire early: the measured
#: error is at least the true one, so only float slack is allowed below zero.
TIMING_EARLY_S = 0.002
FAILSAFE_LATE_S = 0.1
TRACKING_MAX_M = 1.0
TRACKING_RMS_M = 0.5

GUIDED = int(mav.PlaneMode.GUIDED)
LOITER = int(mav.PlaneMode.LOITER)
RTL = int(mav.PlaneMode.RTL)
MANUAL = int(mav.PlaneMode.MANUAL)


def hb_from(sysid: int, mode: int | None = None) -> Any:
    def pred(m: Any) -> bool:
        return (m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid
                and (mode is None or m.custom_mode == mode))
    return pred


def rate_of(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0])


def param_echo(name: str, value: float) -> Callable[[Any], bool]:
    """Matches the PARAM_VALUE that confirms ``name = value``."""
    return lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name and m.param_value == value


def fleet_subprocess(fleet_process_factory: Any, client_factory: Any) -> tuple[FleetProcess, MavClient]:
    """One vehicle in its own process (its timing does not share the test's interpreter), a client on
    its port and the loopback control port (``stats``) for its counters."""
    fp: FleetProcess = fleet_process_factory("--count", "1", "--base-port", "0", "--no-out",
                                             "--control-port", "0", "--duration", "55")
    return fp, client_factory(fp.ports[1])


def link_stats(fp: FleetProcess) -> dict[str, Any]:
    assert fp.control_port is not None
    stats: dict[str, Any] = json.loads(control(fp.control_port, "stats"))["vehicles"]["1"]
    return stats


def no_link_errors(fp: FleetProcess) -> None:
    st = link_stats(fp)
    assert (st["handler_errors"], st["step_errors"]) == (0, 0), st


# ------------------------------------------------------------------------- pure pieces

