"""The shared fixtures surface real failures: a fleet loop that dies mid-test, swallowed handler
exceptions, a fleet process that cannot start, and a start-up that never comes."""

from __future__ import annotations

import sys
import time
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.mavlink import mavlink2 as ml
from tests.conftest import FleetProcess, FleetThread, MavClient

pytestmark = pytest.mark.timeout(60)


def _boom(*_a: Any) -> Any:
    raise RuntimeError("injected fleet failure")


def test_fleet_thread_error_after_startup_is_reraised() -> None:
    ft = FleetThread().start()
    try:
        ft.call(lambda: setattr(ft.fleet.links[0], "tick", _boom))  # the physics loop itself raises
        deadline = time.monotonic() + 5
        while ft._thread.is_alive():
            assert time.monotonic() < deadline, "the fleet loop survived a raising tick"
            time.sleep(0.01)
        with pytest.raises(RuntimeError, match="the fleet thread failed") as info:
            ft.call(lambda: None)
        assert "injected fleet failure" in repr(info.value.__cause__)
        with pytest.raises(RuntimeError, match="injected fleet failure"):
            ft.stop()
    finally:
        ft.fleet.request_stop()


def test_swallowed_handler_errors_fail_the_teardown_check() -> None:
    ft = FleetThread().start()
    c = MavClient(ft.ports[0])
    try:
        c.heartbeat()
        c.wait_for("LOCAL_POSITION_NED", timeout=3)
        ft.call(lambda: setattr(ft.fleet.vehicles[0], "on_setpoint", _boom))
        for _ in range(2):
            c.send(ml.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mav.TYPE_MASK_POS_VEL, 0, 0, -100, 31, 0, 0, 0, 0, 0, 0, 0))
        deadline = time.monotonic() + 3
        while ft.error_counts()[1] != (2, 0):
            assert time.monotonic() < deadline, ft.error_counts()
            time.sleep(0.01)
        with pytest.raises(AssertionError, match=r"\{1: \(2, 0\)\}"):
            ft.assert_no_errors()
        ft.expect_errors(1, 2)  # declared: the same counts now pass
        ft.assert_no_errors()
    finally:
        c.close()
        ft.stop()


def test_fleet_process_start_failure_reports_its_stderr() -> None:
    t0 = time.monotonic()
    with pytest.raises(AssertionError) as info:
        FleetProcess(["--count", "1", "--bind", "203.0.113.1"])  # refused: loopback only (TEST-NET-3)
    text = str(info.value)
    assert "exited with code 2" in text and "is not loopback" in text, text  # its own stderr line
    assert "I/O operation on closed file" not in text
    assert time.monotonic() - t0 < 15


def test_fleet_process_start_timeout_is_honoured() -> None:
    """A process that prints nothing: the start-up wait gives up at its deadline."""
    t0 = time.monotonic()
    with pytest.raises(AssertionError, match=r"not ready within 1\.0 s"):
        FleetProcess([], timeout=1.0,
                     program=[sys.executable, "-c", "import sys, time; print('x', file=sys.stderr); "
                              "sys.stderr.flush(); time.sleep(20)"])
    assert time.monotonic() - t0 < 8.0
    # (the process was killed: nothing lingers for 20 s)
