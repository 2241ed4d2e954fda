"""Benchmarks of the live ground station on loopback (``run() -> dict``; not a test file).

Real processes (``vehicle-sim`` and ``gcs serve``), the ground station's own figures from its ``--report``
JSON (:class:`gcs.service.tick_stats.TickStats`):

* ``live_tick_p50_ms`` / ``live_tick_p99_ms``: compute + send of one control tick (liveness, observers,
  law, setpoints encoded and sent to every vehicle, the run record), for 5, 50 and 100 vehicles (dicts
  keyed ``"5"``, ``"50"``, ``"100"``); ``live_lateness_p50_ms`` / ``live_lateness_p99_ms``: how late the
  tick started against its deadline (the asyncio loop's scheduling, the receive work of the telemetry);
  ``live_ticks`` / ``live_skipped_ticks``: how many ticks were measured / skipped. Goals: tick p99 under
  5 ms at 50 vehicles and under 10 ms at 100. The 100-vehicle fleet runs its physics at 50 Hz and streams
  LOCAL_POSITION_NED at 25 Hz (``BENCH_FLEETS``): at 100 Hz / 50 Hz the simulator alone needs more than
  the 2 cores of the test machine and its stalls would be measured as the ground station's lateness.
  The graph is the full one, the FRFTC gain certified on the interval its spectrum needs (1 .. N); the
  security schema is off (its tick is measured in bench_security).
* ``inproc_tick_p50_ms`` / ``inproc_tick_p99_ms`` (wall clock) and ``inproc_tick_cpu_p50_ms`` /
  ``inproc_tick_cpu_p99_ms`` (CPU time of the thread: what the tick costs when nothing else wants the
  core): the same tick body in this process on fake, exactly-flying views, sends to a sink socket; on a
  shared, loaded machine the wall-clock p99 of the real service mostly measures the other processes.
* ``link_loss_detect_s``: from a vehicle's last frame to the ground station's "link lost" (its own clock;
  the adaptive limit of :mod:`gcs.links.gap_model`, ceiling ``link_timeout_s`` = 0.25 s), median of 10
  timed cuts (``SIM_LINK_CUT_S`` = 0.6 s through the fleet's control port); ``link_loss_detect_max_s``
  the worst. Goal: within 0.15 s on a clean link (issue 13 item 9).
"""

from __future__ import annotations

import json
import re
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.live_helpers import FORMATION_STARTED, Proc, control, start_fleet, start_gcs

#: vehicles -> (fleet physics Hz, LOCAL_POSITION_NED Hz, formation seconds measured)
BENCH_FLEETS: dict[int, tuple[float, float, float]] = {5: (100.0, 50.0, 10.0), 50: (100.0, 50.0, 10.0),
                                                       100: (50.0, 25.0, 10.0)}
LOST = re.compile(r"^gcs t=[\d.]+s: vehicle (\d+) link lost \(silent ([\d.]+) s\)")


def _config(tmp: Path, n: int, telemetry_hz: float, security: bool = False) -> Path:
    hi = max(5.5, n + 1.0)
    f = tmp / f"serve_{n}.toml"
    f.write_text(f"[bus]\nenabled = false\n[link]\ntelemetry_hz = {telemetry_hz}\nlisten = \"127.0.0.1:0\"\n"
                 f"[fleet]\nfollowers = {list(range(2, n + 1))}\nstartup_timeout_s = 60.0\n"
                 f"[control]\nlambda_interval = [0.95, {hi}]\n"
                 f"[security]\nenabled = {'true' if security else 'false'}\n")
    return f


def _fly(tmp: Path, n: int) -> dict[str, Any]:
    physics_hz, telemetry_hz, seconds = BENCH_FLEETS[n]
    report = tmp / f"report_{n}.json"
    procs: list[Proc] = []
    try:
        gcs, port = start_gcs("--config", str(_config(tmp, n, telemetry_hz)), "--no-forward", "--no-tlog",
                              "--duration", str(seconds), "--report", str(report), timeout=60.0)
        procs.append(gcs)
        fleet, _, _ = start_fleet("--count", str(n), "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                  "--physics-hz", str(physics_hz), timeout=60.0)
        procs.append(fleet)
        gcs.wait_line(FORMATION_STARTED, 60.0)
        gcs.wait_line(r"^gcs: stopped:", seconds + 30.0)
        if gcs.proc.wait(30) != 0:
            raise RuntimeError(f"gcs serve with {n} vehicles failed:\n{gcs.text()}")
    finally:
        for p in reversed(procs):
            p.kill()
    return dict(json.loads(report.read_text()))


def _link_loss(tmp: Path, cuts: int = 10) -> list[float]:
    procs: list[Proc] = []
    silent: list[float] = []
    try:
        gcs, port = start_gcs("--config", str(_config(tmp, 5, 50.0)), "--no-forward", "--no-tlog")
        procs.append(gcs)
        fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                    "--control-port", "0")
        procs.append(fleet)
        assert ctl is not None
        gcs.wait_line(FORMATION_STARTED, 30.0)
        for s in range(1, 6):  # a link that never came up cannot be lost
            gcs.wait_line(re.compile(rf"^gcs t=[\d.]+s: vehicle {s} link up"), 10.0)
        for k in range(cuts):
            sysid = 2 + k % 4
            mark = len(gcs.out)
            reply = control(ctl, f"set {sysid} SIM_LINK_CUT_S 0.6")
            if not reply.startswith("ok"):
                raise RuntimeError(f"control port: {reply}")
            m = gcs.wait_line(LOST, 5.0, start=mark)
            if int(m.group(1)) != sysid:
                raise RuntimeError(f"cut {sysid}, lost {m.group(1)}:\n{gcs.text()}")
            silent.append(float(m.group(2)))
            gcs.wait_line(re.compile(rf"^gcs t=[\d.]+s: vehicle {sysid} link up"), 5.0, start=mark)
    finally:
        for p in reversed(procs):
            p.kill()
    return silent


def _tick_cost(n: int, ticks: int = 1500) -> tuple[float, float, float, float]:
    """The service's tick body in this process on fake, exactly-flying views (loopback sends to a sink
    socket): wall-clock and CPU-time (``thread_time``: without the time other processes took the core)
    p50/p99 in ms. The same calls as ``LiveService._ticks`` (liveness, FormationLoop.tick, one
    SET_POSITION_TARGET_LOCAL_NED per vehicle built and sent, the run record)."""
    import asyncio
    import gc
    import math
    import socket

    import numpy as np

    from gcs.links.vehicle_view import PositionSample
    from gcs.service.config import build_serve_config
    from gcs.service.runner import _TYPE_MASK, LiveService

    async def main() -> tuple[float, float, float, float]:
        cfg = build_serve_config({"link": {"listen": "127.0.0.1:0", "forward": None, "tlog_dir": None},
                                  "fleet": {"followers": list(range(2, n + 1))},
                                  "control": {"lambda_interval": [0.95, max(5.5, n + 1.0)]},
                                  "security": {"enabled": False}})
        svc = LiveService(cfg, say=lambda line: None)
        await svc.link.open()
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sink.setblocking(False)
        addr = ("127.0.0.1", sink.getsockname()[1])
        w, r = math.pi / 20, 200.0

        def feed(t: float) -> None:
            for i, sid in enumerate(cfg.fleet.sysids):
                v = svc.link.views[sid]
                a = w * t
                v.addr, v.mode, v.heartbeats = addr, 15, 1
                pos = (r * math.cos(a) - r + 10 * i, r * math.sin(a) + 10 * i, -100.0)
                vel = (-r * w * math.sin(a), r * w * math.cos(a), 0.0)
                v.sample = PositionSample(pos, vel, int(t * 1e3), t, t)
                v.liveness.on_message(t)

        t0 = time.monotonic()
        feed(t0)
        feed(t0 + 0.2)
        t0 += 0.2
        svc.t0_mono = t0
        svc.loop.start(svc.link.views, t0)
        wall: list[float] = []
        cpu: list[float] = []
        gc.collect()
        for k in range(1, ticks + 1):
            t = t0 + k / cfg.control.rate_hz
            feed(t)
            w0, c0 = time.perf_counter(), time.thread_time()
            svc.link.update_liveness(t)
            sps, snap = svc.loop.tick(t - t0, t, svc.link.views)
            for sp in sps:  # as LiveService's tick sends them (runner.py)
                e = sp.extrapolated(t)
                svc.link.send_setpoint(e.sysid, int((t - t0) * 1000), _TYPE_MASK, e.pos_ned_m, e.vel_ned_mps,
                                       e.acc_ned_mps2, e.yaw_rad)
            svc.recorder.record(snap)
            cpu.append(time.thread_time() - c0)
            wall.append(time.perf_counter() - w0)
            while True:
                try:
                    sink.recv(4096)
                except BlockingIOError:
                    break
        svc.link.close()
        sink.close()
        wa, ca = np.asarray(wall[100:]) * 1e3, np.asarray(cpu[100:]) * 1e3
        return (float(np.percentile(wa, 50)), float(np.percentile(wa, 99)), float(np.percentile(ca, 50)),
                float(np.percentile(ca, 99)))

    return asyncio.run(main())


def run() -> dict[str, Any]:
    out: dict[str, Any] = {k: {} for k in ("live_tick_p50_ms", "live_tick_p99_ms", "live_lateness_p50_ms",
                                           "live_lateness_p99_ms", "live_ticks", "live_skipped_ticks")}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-live-") as d:
        tmp = Path(d)
        for n in BENCH_FLEETS:
            rep = _fly(tmp, n)
            key = str(n)
            out["live_tick_p50_ms"][key] = round(rep["compute_p50_ms"], 3)
            out["live_tick_p99_ms"][key] = round(rep["compute_p99_ms"], 3)
            out["live_lateness_p50_ms"][key] = round(rep["lateness_p50_ms"], 3)
            out["live_lateness_p99_ms"][key] = round(rep["lateness_p99_ms"], 3)
            out["live_ticks"][key] = rep["ticks"]
            out["live_skipped_ticks"][key] = rep["skipped_ticks"]
        for n in BENCH_FLEETS:
            w50, w99, c50, c99 = _tick_cost(n)
            for name, val in (("inproc_tick_p50_ms", w50), ("inproc_tick_p99_ms", w99),
                              ("inproc_tick_cpu_p50_ms", c50), ("inproc_tick_cpu_p99_ms", c99)):
                out.setdefault(name, {})[str(n)] = round(val, 3)
        silent = _link_loss(tmp)
    out["link_loss_detect_s"] = round(statistics.median(silent), 4)
    out["link_loss_detect_max_s"] = round(max(silent), 4)
    out["live_fleets"] = {str(n): {"physics_hz": p, "telemetry_hz": t, "seconds": s}
                          for n, (p, t, s) in BENCH_FLEETS.items()}
    out["bench_live_s"] = round(time.perf_counter() - t0, 1)
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
