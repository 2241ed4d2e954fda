"""A third-party Zenoh subscriber for the tests and the benchmark: plain eclipse-zenoh plus
``protocol.messages``, and nothing of ``gcs`` (it checks, and reports, that it never loads it).

``python tests/zenoh_probe.py ENDPOINT KEY [--mode client|peer] [--usrpwd USER:PASSWORD]`` (the
zenoh user/password of a service with credentials): prints ``ready``, then one JSON
line per sample ``{"key", "schema", "error", "t_rx", "payload"}`` (``t_rx``: wall clock when the
zenoh callback ran) (the payload decoded with
``protocol.messages.decode``; ``error`` when it does not decode), and on SIGINT/SIGTERM or a closed
stdin a last line ``{"end": true, "gcs_loaded": bool, "received": n}``, then exit 0.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # protocol/ of this checkout

import zenoh

from protocol import messages


def main(endpoint: str, key: str, mode: str, usrpwd: str | None = None) -> int:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if usrpwd:
        user, _, password = usrpwd.partition(":")
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    received = 0
    inbox: queue.Queue[tuple[float, str, bytes]] = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:  # stamp on arrival, hand off, never block
        inbox.put((time.time(), str(sample.key_expr), sample.payload.to_bytes()))

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(key, on_sample)
        try:
            print("ready", flush=True)
            while not stop.is_set():
                try:
                    t_rx, key_expr, raw = inbox.get(timeout=0.05)
                except queue.Empty:
                    continue
                received += 1
                line: dict[str, object] = {"key": key_expr, "t_rx": t_rx}
                try:
                    msg = messages.decode(raw)
                    line.update(schema=msg.SCHEMA, error=None, payload=msg.to_dict())
                except messages.PayloadError as exc:
                    line.update(schema=None, error=str(exc), payload=raw.decode("utf-8", "replace"))
                print(json.dumps(line), flush=True)
        finally:
            sub.undeclare()
    print(json.dumps({"end": True, "gcs_loaded": "gcs" in sys.modules, "received": received}), flush=True)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("endpoint")
    ap.add_argument("key")
    ap.add_argument("--mode", default="client", choices=("client", "peer"))
    ap.add_argument("--usrpwd", default=None, metavar="USER:PASSWORD")
    a = ap.parse_args()
    raise SystemExit(main(a.endpoint, a.key, a.mode, a.usrpwd))
