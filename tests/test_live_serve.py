"""``gcs serve`` flying a ``vehicle-sim`` fleet over loopback: real processes, the vehicles' own telemetry.

The formation is measured by a probe on the ground station's forwarding port from the vehicles'
LOCAL_POSITION_NED (not from the ground station's own figures).
"""

from __future__ import annotations

import itertools
import math
import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.live_helpers import Probe, Proc, start_fleet, start_gcs

pytestmark = pytest.mark.slow

PAPER_OFFSETS = {2: (10.0, 10.0), 3: (20.0, 20.0), 4: (30.0, 30.0), 5: (40.0, 40.0)}
CENTRE = re.compile(r"circle centre \(N, E\) = \((-?[\d.]+), (-?[\d.]+)\) m")


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.kill()


@pytest.fixture
def probe() -> Iterator[Probe]:
    p = Probe()
    yield p
    p.close()


def _config(tmp_path: Path, offsets: dict[int, tuple[float, float]], extra: str = "") -> Path:
    rows = ", ".join(f"[{dn}, {de}]" for dn, de in offsets.values())
    f = tmp_path / "serve.toml"
    # no zenoh (parallel tests would share tcp/127.0.0.1:7447); the event log in the test's directory
    f.write_text(f"[bus]\nenabled = false\n[control]\nh = [{rows}]\n[security]\nenabled = false\n"
                 f"event_log = '{tmp_path / 'events.jsonl'}'\n{extra}")
    return f


def test_formation_converges_from_a_20_m_offset_and_stays_on_the_circle(
        tmp_path: Path, procs: list[Proc], probe: Probe) -> None:
    """The fleet starts in the paper's line formation; the ground station wants follower sysid 3 20 m
    further north than it starts. Every follower is within 5 m of its slot within 30 s, and stays
    within 5 m for 10 s more, with the leader on the 200 m circle."""
    offsets = dict(PAPER_OFFSETS)
    offsets[3] = (40.0, 20.0)  # starts at (20, 20): 20 m from its slot
    gcs, port = start_gcs("--config", str(_config(tmp_path, offsets)), "--listen", "127.0.0.1:0",
                          "--forward", f"127.0.0.1:{probe.port}", "--no-tlog")
    procs.append(gcs)
    fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}")
    procs.append(fleet)
    m = gcs.wait_line(CENTRE, 20.0)
    centre = (float(m.group(1)), float(m.group(2)))
    probe.wait(lambda p: len(p.pos) == 5, 10.0, "telemetry of 5 vehicles")
    first = probe.formation_errors(offsets)
    assert first[3] > 15.0, first  # the offset is really there at the start
    t0 = time.monotonic()
    # within 5 m (with a margin: 4 m, so the measurement's noise at the crossing does not count)
    probe.wait(lambda p: max(p.formation_errors(offsets).values()) < 4.0, 30.0, "every follower within 4 m")
    converged_s = time.monotonic() - t0
    worst = 0.0
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        worst = max(worst, *probe.formation_errors(offsets).values())
        _, n, e, _, _ = probe.pos[1]
        assert abs(math.hypot(n - centre[0], e - centre[1]) - 200.0) < 5.0
        time.sleep(0.1)
    final = max(probe.formation_errors(offsets).values())
    print(f"converged from {first[3]:.1f} m to 4 m in {converged_s:.1f} s; worst error over the next 10 s "
          f"{worst:.2f} m, at the end {final:.2f} m")
    assert worst < 5.0
    assert gcs.stop(signal.SIGINT) == 0
    assert any(line.startswith("gcs: stopped:") for line in gcs.out)


LOST = re.compile(r"^gcs t=([\d.]+)s: vehicle (\d+) link lost \(silent ([\d.]+) s\)")


def test_a_cut_link_is_lost_within_0_3_s_of_its_last_frame(tmp_path: Path, procs: list[Proc],
                                                             probe: Probe) -> None:
    """SIM_LINK_CUT on vehicle 4 (through the fleet's control port): the ground station marks its link
    lost within 0.3 s of the last frame it got from it (link_timeout_s = 0.25 s at 50 Hz telemetry)."""
    from tests.live_helpers import control

    gcs, port = start_gcs("--config", str(_config(tmp_path, PAPER_OFFSETS)), "--listen", "127.0.0.1:0",
                          "--forward", f"127.0.0.1:{probe.port}", "--no-tlog")
    procs.append(gcs)
    fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                "--control-port", "0")
    procs.append(fleet)
    assert ctl is not None
    gcs.wait_line(CENTRE, 20.0)
    mark = len(gcs.out)
    time.sleep(1.0)  # flying
    assert control(ctl, "cut 4").startswith("ok 4")
    m = gcs.wait_line(LOST, 5.0, start=mark)
    detected = time.monotonic()
    last_frame = probe.heard[4]  # the last frame of vehicle 4 the ground station forwarded
    assert int(m.group(2)) == 4
    silent = float(m.group(3))
    print(f"link loss detected {silent:.3f} s after the last frame (ground station's clock); "
          f"{detected - last_frame:.3f} s seen from the test")
    assert 0.25 <= silent < 0.3
    assert detected - last_frame < 0.4  # plus the stdout pipe to this test
    assert not any(LOST.match(line) and LOST.match(line).group(2) != "4" for line in gcs.out[mark:])  # type: ignore[union-attr]


def _ace(samples: list[tuple[float, dict[int, float]]]) -> float:
    """Integral of the squared formation errors (m^2 s) from probe samples (t, {sysid: |e|})."""
    total = 0.0
    for (t0, e0), (t1, _) in itertools.pairwise(samples):
        total += sum(v * v for v in e0.values()) * (t1 - t0)
    return total


def test_lossy_link_20_percent_drop_and_jitter_holds_the_formation(tmp_path: Path, procs: list[Proc]
                                                                    ) -> None:
    """Through a lossy UDP proxy (20 % drop and 0-20 ms jitter, both directions) the formation holds with
    an ACE at most twice the clean run's (both measured from the fleets' own telemetry, sent straight to
    a probe), and no link is reported lost over 60 s. The two runs fly at the same time; each starts
    with one follower 10 m off its slot."""
    from tests.live_helpers import LossyProxy

    offsets = dict(PAPER_OFFSETS)
    offsets[3] = (30.0, 20.0)
    cfg = _config(tmp_path, offsets)
    runs: dict[str, tuple[Proc, Probe, list[Any]]] = {}
    proxy = None
    try:
        for name in ("clean", "lossy"):
            pr = Probe(offsets)
            gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--no-forward",
                                  "--no-tlog")
            procs.append(gcs)
            dest = port
            if name == "lossy":
                proxy = LossyProxy(("127.0.0.1", port), drop=0.2, jitter_s=0.02, seed=3)
                dest = proxy.port
            fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{dest}",
                                      "--out", f"127.0.0.1:{pr.port}")
            procs.append(fleet)
            runs[name] = (gcs, pr, [])
        t0 = {}
        for name, (gcs, _pr, _) in runs.items():
            gcs.wait_line(CENTRE, 20.0)
            t0[name] = gcs.last_match_t  # this run's formation start: each is measured from its own
        time.sleep(max(t0.values()) + 58.5 - time.monotonic())
        for name, (_, pr, samples) in runs.items():
            samples[:] = [x for x in list(pr.errors) if t0[name] <= x[0] <= t0[name] + 58.0]
            assert samples[-1][0] - samples[0][0] > 55.0
        ace = {name: _ace(smp) for name, (_, _, smp) in runs.items()}
        worst_end = {name: max(smp[-1][1].values()) for name, (_, _, smp) in runs.items()}
        assert proxy is not None
        print(f"ACE over 60 s: clean {ace['clean']:.2f}, lossy {ace['lossy']:.2f} m^2 s (ratio "
              f"{ace['lossy'] / ace['clean']:.2f}); final worst error clean {worst_end['clean']:.2f} m, "
              f"lossy {worst_end['lossy']:.2f} m; proxy dropped {proxy.dropped} of "
              f"{proxy.dropped + proxy.forwarded} datagrams")
        assert proxy.dropped / (proxy.dropped + proxy.forwarded) == pytest.approx(0.2, abs=0.02)
        assert ace["lossy"] <= 2.0 * ace["clean"]
        assert worst_end["lossy"] < 1.0
        # counted once both runs fly: the second run's start-up (imports, synthesis) is this test's own
        # CPU load and can starve the first run's processes for a moment on 2 cores
        both = max(t0.values()) + 1.0
        for name, (gcs, _, _) in runs.items():
            lost = [ln for ln, t in zip(gcs.out, gcs.out_t, strict=True) if LOST.match(ln) and t >= both]
            assert not lost, (name, gcs.text())
    finally:
        if proxy is not None:
            proxy.close()
        for _, pr, _ in runs.values():
            pr.close()
