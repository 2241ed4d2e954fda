"""The command plane's authentication overhead for ``make bench`` (``run() -> dict``), loopback only.

The same :class:`gcs.bus.Bus` (embedded peer, commands answered on an asyncio loop in a thread) is
run twice: without credentials, and with them (zenoh user/password, the access-control rules of the
roles, the reply MAC). Measured per mode:

* ``cmd_round_trip_ms`` {no_auth, auth} x {p50, p99, mean}, ``overhead_p50_ms``: an ``isolate``
  query from an open client session to its reply, decoded (and, with credentials, the nonce attached
  and the reply's MAC checked) -- ``ROUNDS`` round trips after ``WARMUP``;
* ``cmd_send_command_ms`` {no_auth, auth} x {p50, p99}: :func:`gcs.bus.send_command` as ``gcs cmd``
  runs it, a session opened (and authenticated) per call -- ``COLD`` calls.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

ROUNDS = 300
WARMUP = 30
COLD = 20
FID = "bench-auth"


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[max(0, min(len(s) - 1, round(q / 100.0 * (len(s) - 1))))]


def _summary(ms: list[float]) -> dict[str, float]:
    return {"p50": round(_pct(ms, 50), 3), "p99": round(_pct(ms, 99), 3),
            "mean": round(statistics.fmean(ms), 3), "n": len(ms)}


def _measure(creds: Any) -> tuple[list[float], list[float]]:
    import zenoh

    from gcs.bus import Bus, auth, send_command
    from gcs.bus.client import client_session
    from protocol import keys
    from protocol import messages as m
    from tests.bus_support import LoopThread, endpoint, free_port, wait_until

    ep = endpoint(free_port())
    cmd = m.IsolateCmd(sysid=3)
    payload = cmd.to_json()
    key = keys.cmd(FID, cmd.cmd)
    warm: list[float] = []
    cold: list[float] = []
    with LoopThread() as lt:
        bus = Bus(FID, listen=[ep], credentials=creds)
        try:
            bus.start(lt.loop, lambda c: m.CommandReply.success(c.cmd, epoch=1))
            wait_until(lambda: bus.status().connected, 10, "the bus session")
            with client_session(ep, credentials=creds, user="operate", timeout_s=10.0) as s:
                wait_until(lambda: list(s.get(keys.config(FID), timeout=1.0)) or True, 5, "a session")
                for i in range(WARMUP + ROUNDS):
                    t0 = time.perf_counter()
                    nonce = auth.new_nonce() if creds is not None else None
                    replies = list(s.get(key, payload=payload, attachment=nonce, timeout=5.0,
                                         target=zenoh.QueryTarget.ALL))
                    sample = replies[0].ok if replies else None
                    if sample is None:
                        raise RuntimeError(f"round {i}: no reply")
                    reply = m.CommandReply.from_json(sample.payload.to_bytes())
                    if nonce is not None and not auth.reply_genuine(creds.service_key, nonce, reply):
                        raise RuntimeError(f"round {i}: the reply's MAC does not check")
                    dt = (time.perf_counter() - t0) * 1e3
                    if i >= WARMUP:
                        warm.append(dt)
            for _ in range(COLD):
                t0 = time.perf_counter()
                r = send_command(cmd, formation_id=FID, connect=ep, timeout_s=10.0, auth=creds is not None,
                                 credentials=creds)
                cold.append((time.perf_counter() - t0) * 1e3)
                if not r.ok:
                    raise RuntimeError(f"send_command: {r.error}")
        finally:
            bus.close()
    return warm, cold


def run() -> dict[str, Any]:
    from gcs.bus import auth

    with tempfile.TemporaryDirectory() as tmp:
        creds, _ = auth.ensure(Path(tmp) / "frftc")
        plain_warm, plain_cold = _measure(None)
        auth_warm, auth_cold = _measure(creds)
    rt: dict[str, Any] = {"no_auth": _summary(plain_warm), "auth": _summary(auth_warm)}
    rt["overhead_p50_ms"] = round(rt["auth"]["p50"] - rt["no_auth"]["p50"], 3)
    cold: dict[str, Any] = {"no_auth": _summary(plain_cold), "auth": _summary(auth_cold)}
    cold["overhead_p50_ms"] = round(cold["auth"]["p50"] - cold["no_auth"]["p50"], 3)
    return {"cmd_round_trip_ms": rt, "cmd_send_command_ms": cold}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
