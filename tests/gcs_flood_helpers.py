"""A loopback datagram flooder for the ground station's flood tests and benchmarks (bounded in time).

``python -m tests.gcs_flood_helpers --target 127.0.0.1:PORT --rate 50000 --seconds 15`` sends garbage
datagrams (MAVLink-2-looking starts with random bodies, and plain noise) from one socket at ``rate``
per second for ``seconds`` seconds, then prints ``sent N`` and exits. It runs in its own process so
the sender does not share the ground station's interpreter. :func:`rss_mb` reads a process's
resident memory from /proc.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def payloads(n: int = 256) -> list[bytes]:
    out = []
    for i in range(n):
        body = os.urandom(8 + i % 40)
        out.append((b"\xfd" + body) if i % 2 == 0 else body)
    return out


def flood(target: tuple[str, int], rate: float, seconds: float) -> int:
    data = payloads()
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        t0 = time.monotonic()
        end = t0 + seconds
        chunk = max(1, int(rate / 1000))  # paced in 1 ms chunks
        while True:
            now = time.monotonic()
            if now >= end:
                break
            due = int((now - t0) * rate)
            while sent < due:
                for _ in range(chunk):
                    try:  # noqa: SIM105 - suppress() costs more than the send in this loop
                        s.sendto(data[sent & 255], target)
                    except OSError:  # a full send buffer: the datagram is lost, as on a real flood
                        pass
                    sent += 1
            time.sleep(0.0005)
    return sent


def start_flood(target: tuple[str, int], rate: float, seconds: float) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "tests.gcs_flood_helpers", "--target",
                             f"{target[0]}:{target[1]}", "--rate", str(rate), "--seconds", str(seconds)],
                            stdout=subprocess.PIPE, text=True, cwd=REPO, env=env)


def flood_result(p: subprocess.Popen[str], timeout: float) -> int:
    out, _ = p.communicate(timeout=timeout)
    for line in out.splitlines():
        if line.startswith("sent "):
            return int(line.split()[1])
    raise RuntimeError(f"the flooder printed no count: {out!r}")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--target", required=True)
    ap.add_argument("--rate", type=float, required=True)
    ap.add_argument("--seconds", type=float, required=True)
    a = ap.parse_args()
    host, port = a.target.rsplit(":", 1)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print("loopback only", file=sys.stderr)
        return 2
    print(f"sent {flood((host, int(port)), a.rate, min(a.seconds, 300.0))}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
