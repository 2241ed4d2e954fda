"""Benchmark of a fleet under attack (``run() -> dict``; not a test file). Loopback only, bounded (< 60 s).

A one-vehicle fleet runs as a subprocess (``vehicle_sim.cli``, its physics in its own process). A
legitimate GCS on the vehicle's own port sends 1 Hz heartbeats. Then, at the same time:

* the D1 attack of issue 10: 5,000 PARAM_REQUEST_LIST, each from a new ephemeral source port;
* the D3 flood: HEARTBEATs from 500 new source ports per second for :data:`FLOOD_S` seconds.

Figures:

* ``attack_late_steps``: physics steps that ended after their deadline during the attack window
  (control port ``stats``), with ``attack_steps`` and ``attack_max_lag_ms`` beside it, and
  ``attack_baseline_late_steps`` / ``attack_baseline_steps``: the same count over a window of the
  same length just before the attack (the machine's own share: other load makes steps late too);
* ``attack_param_list_s``: from the GCS's PARAM_REQUEST_LIST (sent 1 s into the attack) to its last
  missing PARAM_VALUE (target < 1 s);
* ``attack_legit_telemetry_hz``: LOCAL_POSITION_NED rate at the GCS over the flood (target 50 +-10 %);
* ``attack_peer_refused``, ``attack_rx_overflow``: newcomers refused by the peer table, datagrams
  dropped on the full receive queue.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from protocol.mavlink import mavlink2 as ml
from tests.attack_helpers import LOOPBACK, HeartbeatPump, flood_from_new_ports
from tests.conftest import FleetProcess, MavClient, control

LIST_REQUESTS = 5000
FLOOD_HZ = 500.0
FLOOD_S = 8.0


def _stats(ctl: int) -> dict[str, Any]:
    return dict(json.loads(control(ctl, "stats")))


def run() -> dict[str, Any]:
    fp = FleetProcess(["--count", "1", "--base-port", "0", "--no-out", "--control-port", "0"])
    gcs: MavClient | None = None
    try:
        assert fp.control_port is not None
        ctl, port = fp.control_port, fp.ports[1]
        target = (LOOPBACK, port)
        gcs = MavClient(port)
        with HeartbeatPump(gcs, period_s=1.0):
            deadline = time.monotonic() + 10
            while len(gcs.messages("HEARTBEAT")) < 3:  # ~2 s: two GCS beats heard, a known peer
                if time.monotonic() > deadline:
                    raise RuntimeError("the fleet did not answer the GCS")
                time.sleep(0.05)
            base0 = _stats(ctl)
            time.sleep(FLOOD_S)  # the baseline window: nothing but the GCS
            before = _stats(ctl)
            req = gcs.encoder.encode(ml.MAVLink_param_request_list_message(1, 1))
            hb = gcs.encoder.encode(ml.MAVLink_heartbeat_message(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID,
                                                                 0, 0, 0, 3))
            sent: dict[str, int] = {}
            stop = threading.Event()

            def d1() -> None:
                sent["list"] = flood_from_new_ports(target, req, LIST_REQUESTS, stop=stop)

            def d3() -> None:
                sent["flood"] = flood_from_new_ports(target, hb, int(FLOOD_HZ * FLOOD_S), rate_hz=FLOOD_HZ,
                                                     stop=stop)

            t_attack = time.monotonic()
            threads = [threading.Thread(target=f, daemon=True) for f in (d1, d3)]
            for th in threads:
                th.start()
            time.sleep(1.0)  # the attack is under way
            t_req = time.monotonic()
            gcs.send(ml.MAVLink_param_request_list_message(1, 1))
            list_s = float("nan")
            deadline = t_req + 20
            while time.monotonic() < deadline:
                got = gcs.messages("PARAM_VALUE", since=t_req)
                if got and len({m.param_index for _, m in got}) == got[0][1].param_count:
                    list_s = max(t for t, _ in got) - t_req
                    break
                time.sleep(0.01)
            for th in threads:
                th.join(FLOOD_S + 30)
            stop.set()
            t_end = time.monotonic()
            after = _stats(ctl)
        lpn = [t for t, _ in gcs.messages("LOCAL_POSITION_NED", since=t_attack + 0.5) if t <= t_end]
        rate = (len(lpn) - 1) / (lpn[-1] - lpn[0]) if len(lpn) > 1 else 0.0
        tot0, tot1 = before["totals"], after["totals"]
        return {
            "attack_late_steps": int(after["late_steps"] - before["late_steps"]),
            "attack_steps": int(after["steps"] - before["steps"]),
            "attack_baseline_late_steps": int(before["late_steps"] - base0["late_steps"]),
            "attack_baseline_steps": int(before["steps"] - base0["steps"]),
            "attack_max_lag_ms": round(1e3 * float(after["max_lag_s"]), 2),
            "attack_param_list_s": round(list_s, 3),
            "attack_legit_telemetry_hz": round(rate, 2),
            "attack_list_requests_sent": sent.get("list", 0),
            "attack_flood_ports_sent": sent.get("flood", 0),
            "attack_window_s": round(t_end - t_attack, 2),
            "attack_peer_refused": int(tot1["rx_peer_refused"] - tot0["rx_peer_refused"]),
            "attack_rx_overflow": int(tot1["rx_dropped_overflow"] - tot0["rx_dropped_overflow"]),
        }
    finally:
        if gcs is not None:
            gcs.close()
        fp.kill()


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
