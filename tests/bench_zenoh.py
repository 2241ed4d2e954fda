"""Zenoh figures for ``make bench`` (``run() -> dict``), measured on this machine, loopback only.

* ``zenoh_state_latency_ms`` {p50, p99, ...}: 2,000 StateMsg published through :class:`gcs.bus.Bus`
  from an asyncio loop at 100 Hz, received by a subscriber in another process
  (tests/zenoh_probe.py, plain eclipse-zenoh): wall-clock receive time in the subscriber's callback
  minus the ``unix_time_s`` stamped into the payload just before ``publish_state``.
* ``zenoh_burst_loss``: a tight burst of raw puts (no pacing) from one process to a subscriber in
  another, with ``CongestionControl.DROP`` (zenoh's default) and ``BLOCK``: the fraction lost.
* ``bus_publish_call_us``: what ``publish_state``/``publish_event`` cost the caller (the tick).
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from typing import Any

N_STATES = 2000
RATE_HZ = 100.0
BURST_N = 20_000
BURST_BYTES = 1000


def _percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    k = max(0, min(len(s) - 1, round(q / 100.0 * (len(s) - 1))))
    return s[k]


def _settle(count: Any, timeout_s: float, quiet_s: float = 1.5) -> int:
    """Wait until ``count()`` stops growing for ``quiet_s`` (bounded by ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    last, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        n = count()
        if n != last:
            last, since = n, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            break
        time.sleep(0.05)
    return int(count())


def state_latency() -> dict[str, Any]:
    from gcs.bus import Bus
    from protocol import keys
    from protocol import messages as m
    from tests.bus_support import LoopThread, Probe, endpoint, free_port, wait_until

    fid = "bench"
    ep = endpoint(free_port())
    bus = Bus(fid, listen=[ep], state_queue=4096)

    def msg(i: int) -> m.StateMsg:
        return m.StateMsg(formation_id=fid, sysid=1 + i % 5, role="leader" if i % 5 == 0 else "follower",
                          t_s=i / RATE_HZ, unix_time_s=time.time(), mode="GUIDED", armed=True,
                          status="ACTIVE", link_up=True, link_age_s=0.02, pos_ned_m=(100.0, 200.0, -100.0),
                          vel_ned_mps=(10.0, 27.0, 0.0), slot_ned_m=(100.0, 200.0), error_m=(0.1, -0.2))

    with LoopThread() as lt:
        try:
            bus.start(lt.loop, lambda c: m.CommandReply.failure(c.cmd, "bench"))
            wait_until(lambda: bus.status().connected, 10, "the bus")
            probe = Probe(ep, keys.state_all(fid)).wait_ready()
            try:
                def warm() -> bool:
                    lt.call(lambda: bus.publish_state(msg(0).model_copy(update={"t_s": -1.0})))
                    return bool(probe.samples())
                wait_until(warm, 15, "the subscription", step=0.05)
                n_warm = len(probe.samples())

                async def paced() -> None:
                    import asyncio

                    t0 = time.monotonic()
                    for i in range(N_STATES):
                        await asyncio.sleep(max(0.0, t0 + i / RATE_HZ - time.monotonic()))
                        bus.publish_state(msg(i))

                import asyncio

                asyncio.run_coroutine_threadsafe(paced(), lt.loop).result(N_STATES / RATE_HZ + 30)
                _settle(lambda: len(probe.samples()), 15)
            finally:
                probe.stop()
            samples = [s for s in probe.samples()[n_warm:] if s["payload"]["t_s"] >= 0]
            lat_ms = [(s["t_rx"] - s["payload"]["unix_time_s"]) * 1e3 for s in samples]
            st = bus.status()
        finally:
            bus.close()
    return {
        "p50": round(_percentile(lat_ms, 50), 3), "p99": round(_percentile(lat_ms, 99), 3),
        "max": round(max(lat_ms), 3), "mean": round(statistics.fmean(lat_ms), 3),
        "sent": N_STATES, "received": len(samples), "dropped_at_publisher": st.dropped, "rate_hz": RATE_HZ,
    }


def _burst(congestion: Any) -> dict[str, Any]:
    import zenoh

    from gcs.bus import SessionSettings, zenoh_config
    from tests.bus_support import Probe, endpoint, free_port, wait_until

    ep = endpoint(free_port())
    session = zenoh.open(zenoh_config(SessionSettings(listen=[ep]).entries()))
    pub = None
    try:
        probe = Probe(ep, "bench/burst/**").wait_ready()
        try:
            pub = session.declare_publisher("bench/burst/x", congestion_control=congestion)
            warm_pub = pub
            wait_until(lambda: warm_pub.put(b"w") or probe.samples(), 15, "the subscription", step=0.05)
            n_warm = _settle(lambda: len(probe.samples()), 5, quiet_s=0.5)
            payload = b"x" * BURST_BYTES
            t0 = time.perf_counter()
            for _ in range(BURST_N):
                pub.put(payload)
            put_s = time.perf_counter() - t0
            got = _settle(lambda: len(probe.samples()), 60) - n_warm
        finally:
            probe.stop()
    finally:
        if pub is not None:
            pub.undeclare()
        session.close()
    return {"lost_fraction": round(1.0 - got / BURST_N, 4), "received": got, "put_s": round(put_s, 3)}


def burst_loss() -> dict[str, Any]:
    import zenoh

    return {"n": BURST_N, "payload_bytes": BURST_BYTES,
            "drop": _burst(zenoh.CongestionControl.DROP), "block": _burst(zenoh.CongestionControl.BLOCK)}


def publish_cost() -> dict[str, float]:
    from gcs.bus import Bus
    from gcs.eventlog import EventLog
    from protocol import messages as m

    with tempfile.TemporaryDirectory() as d, EventLog(os.path.join(d, "e.jsonl")) as log:
        bus = Bus("bench", listen=["tcp/127.0.0.1:7447"], event_log=log)  # never started: queues only
        s = m.StateMsg(formation_id="bench", sysid=2, role="follower", t_s=0, unix_time_s=time.time(),
                       mode="GUIDED", armed=True, status="ACTIVE", link_up=True, link_age_s=0.0,
                       pos_ned_m=(0, 0, 0), vel_ned_mps=(0, 0, 0), slot_ned_m=(0, 0), error_m=(0, 0))
        e = m.EventMsg(t_s=0, unix_time_s=time.time(), kind="link_lost", reason="bench", sysid=4, epoch=1)
        out = {}
        for name, fn in (("publish_state", lambda: bus.publish_state(s)),
                         ("publish_event_with_log", lambda: bus.publish_event(e))):
            n = 5000
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            out[name] = round((time.perf_counter() - t0) / n * 1e6, 2)
        bus.close()
    return out


def run() -> dict[str, Any]:
    return {
        "zenoh_state_latency_ms": state_latency(),
        "zenoh_burst_loss": burst_loss(),
        "bus_publish_call_us": publish_cost(),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
