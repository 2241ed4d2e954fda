"""`make bench`: run every benchmark module and write their figures to bench.json.

Each ``tests/bench_*.py`` module exposes ``run() -> dict``; the figures are measured here, in
this process, on this machine. Nothing in this file is a timed test: targets are reported, not
asserted.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

MODULES = ("tests.bench_synthesis", "tests.bench_control", "tests.bench_vehicle", "tests.bench_attack",
           "tests.bench_live", "tests.bench_security", "tests.bench_security_live", "tests.bench_zenoh",
           "tests.bench_formation", "tests.bench_link_loss", "tests.bench_bus_auth", "tests.bench_gcs_rx",
           "tests.bench_gcs_memory", "tests.bench_outage")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench", description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("bench.json"))
    ap.add_argument("--only", action="append", default=[], help="run only this module (repeatable)")
    args = ap.parse_args(argv)
    figures: dict[str, object] = {
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    failed = []
    for name in args.only or MODULES:
        print(f"bench: {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(name)
            result = mod.run()
        except Exception as exc:  # a broken benchmark is reported, the others still run
            print(f"bench: {name} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            failed.append(name)
            continue
        figures.update(result)
        print(f"bench: {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    args.out.write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    print(json.dumps(figures, indent=2, sort_keys=True))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
