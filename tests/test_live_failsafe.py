"""The ground station dies mid-flight (SIGKILL): the vehicles fall back to LOITER by themselves (their
GUID_TIMEOUT), and a new ``gcs serve --reacquire`` takes them back into formation. Follower 3 loiters on
a tighter circle than the others, so the formation is really broken when the second ground station
takes over. Real processes on loopback; the formation and
the modes are measured by a probe the fleet streams to directly (the ground station is dead for a while).
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from protocol.ardupilot import PlaneMode
from tests.live_helpers import (
    FORMATION_STARTED,
    PAPER_OFFSETS,
    Probe,
    Proc,
    control,
    fleet_stats,
    free_udp_port,
    serve_config,
    start_fleet,
    start_gcs,
)

pytestmark = pytest.mark.slow

LOITER = int(PlaneMode.LOITER)
GUIDED = int(PlaneMode.GUIDED)
GUID_TIMEOUT_S = 3.0  # the vehicles' default (vehicle_sim/model/params.py)


def _wait_for(pred: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.1)


def _settled(probe: Probe, since: float, span_s: float, limit_m: float) -> bool:
    """Every sample of the last ``span_s`` (taken after ``since``) has every follower within ``limit_m``."""
    if not probe.errors or probe.errors[-1][0] - span_s < since:
        return False
    end = probe.errors[-1][0]
    recent = [e for t, e in reversed(probe.errors) if t >= end - span_s]
    return max(max(e.values()) for e in recent) < limit_m


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.kill()


def test_sigkilled_gcs_vehicles_loiter_by_themselves_and_reacquire_flies_them_back(
        tmp_path: Path, procs: list[Proc]) -> None:
    offsets = dict(PAPER_OFFSETS)
    probe = Probe(offsets)
    try:
        cfg = serve_config(tmp_path, offsets)
        port = free_udp_port()  # the fleet streams here; the second ground station listens on it too
        gcs1, _ = start_gcs("--config", str(cfg), "--listen", f"127.0.0.1:{port}", "--no-forward",
                            "--no-tlog")
        procs.append(gcs1)
        fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                    "--out", f"127.0.0.1:{probe.port}", "--control-port", "0")
        procs.append(fleet)
        assert ctl is not None
        gcs1.wait_line(FORMATION_STARTED, 20.0)
        # flying on the ground station's setpoints (the timeout only runs once a stream has started)
        _wait_for(lambda: min(v["setpoints_accepted"] for v in fleet_stats(ctl)["vehicles"].values()) >= 50,
                  20.0, "50 setpoints accepted by every vehicle")
        probe.wait(lambda p: len(p.pos) == 5 and max(p.formation_errors(offsets).values()) < 4.0, 30.0,
                   "the formation before the kill")
        assert all(m == GUIDED for m in probe.mode.values()), probe.mode

        # follower 3 will loiter on a tighter circle than the others: the formation breaks up in LOITER
        assert control(ctl, "set 3 WP_LOITER_RAD 150").startswith("ok 3")
        gcs1.proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        assert gcs1.proc.wait(5) == -signal.SIGKILL
        probe.wait(lambda p: all(p.mode.get(s) == LOITER for s in range(1, 6)), GUID_TIMEOUT_S + 7.0,
                   "every vehicle in LOITER after the ground station died")
        first_loiter = {s: next(t for t, m in probe.modes[s] if t > t_kill and m == LOITER) - t_kill
                        for s in range(1, 6)}
        print("LOITER after the kill (s, seen in the 1 Hz heartbeats): "
              + ", ".join(f"{s}: {dt:.1f}" for s, dt in first_loiter.items()))
        # the setpoint timeout, not something sooner (heartbeats at 1 Hz: seen up to 1 s late)
        assert all(GUID_TIMEOUT_S - 0.5 <= dt <= GUID_TIMEOUT_S + 7.0 for dt in first_loiter.values())
        probe.wait(lambda p: p.formation_errors(offsets)[3] > 10.0, 30.0,
                   "follower 3 10 m off its slot in LOITER")
        spread = max(probe.formation_errors(offsets).values())

        mark = len(probe.errors)
        gcs2, _ = start_gcs("--config", str(cfg), "--listen", f"127.0.0.1:{port}", "--no-forward",
                            "--no-tlog", "--reacquire")
        procs.append(gcs2)
        gcs2.wait_line(FORMATION_STARTED, 20.0)
        assert sum("re-acquired in GUIDED" in line for line in gcs2.out) == 5, gcs2.text()
        probe.wait(lambda p: all(p.mode.get(s) == GUIDED for s in range(1, 6)), 5.0,
                   "every vehicle in GUIDED")
        t0 = time.monotonic()
        probe.wait(lambda p: _settled(p, t0, 3.0, 4.0), 60.0,
                   "every follower back within 4 m of its slot for 3 s")
        back_s = time.monotonic() - t0
        worst = 0.0
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            worst = max(worst, *probe.formation_errors(offsets).values())
            time.sleep(0.1)
        assert all(m == GUIDED for m in probe.mode.values()), probe.mode
        print(f"worst error when re-acquired {spread:.1f} m; back within 4 m (3 s long) in {back_s:.1f} s; "
              f"worst over the next 5 s {worst:.2f} m ({len(probe.errors) - mark} samples)")
        assert worst < 5.0
        assert gcs2.stop(signal.SIGINT) == 0
    finally:
        probe.close()
