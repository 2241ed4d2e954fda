"""``gcs drills run [MATRIX.toml] --out DIR [--only NAME,...]``: fly the drill matrix, write the report.

Every drill flies a fresh formation of its own (see :mod:`gcs.drills.harness`); the matrix defaults to
the shipped ``gcs/drills/default.toml``. Exit 0 when every drill passed, 1 when one failed (or could
not be flown), 2 on bad input (a bad matrix: one line naming the field), 130 on Ctrl-C (the report
then holds the drills done so far).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser("drills", help="the drill matrix: each drill in a fresh loopback formation")
    dsub = p.add_subparsers(dest="drills_command", metavar="SUBCOMMAND")
    dsub.required = True
    r = dsub.add_parser("run", help="fly a drill matrix (default: the shipped one) and write the report")
    r.add_argument("matrix", nargs="?", metavar="MATRIX.toml",
                   help="matrix file (default gcs/drills/default.toml)")
    r.add_argument("--out", required=True, metavar="DIR", help="report, figures and one folder per drill")
    r.add_argument("--only", metavar="NAME,...", help="only these drills (comma-separated names)")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    r.set_defaults(func=run)


def _err(msg: str) -> None:
    print(f"gcs drills: error: {msg}", file=sys.stderr, flush=True)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from gcs.drills.matrix import MatrixError, load_matrix

    try:
        matrix = load_matrix(args.matrix)
        only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
        drills = matrix.drills(only)
    except MatrixError as exc:
        _err(str(exc))
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        _err(f"--out {out}: cannot create or write this directory: {exc.strerror or exc}")
        return 2
    load0 = list(os.getloadavg())
    t0 = time.monotonic()
    results: list[Any] = []
    interrupted = False
    try:
        from gcs.drills.harness import fly_drill  # the service's imports: seconds on a loaded machine

        for i, d in enumerate(drills, start=1):
            _say(f"[drills] {i}/{len(drills)} {d.name}: {d.description}")
            r = fly_drill(d, out / d.name, say=_say)
            results.append(r)
            figs = ", ".join(f"{v.type} {'ok' if v.passed else 'FAILED'}" for v in r.verdicts)
            verdict = "PASS" if r.passed else "FAIL"
            _say(f"[drills] {d.name}: {verdict} in {r.timings.get('wall_s', 0.0):.0f} s"
                 + (f" ({r.error})" if r.error else "") + (f": {figs}" if figs else ""))
    except KeyboardInterrupt:
        interrupted = True
        _say("[drills] interrupted: writing the report of the drills done so far")
    from gcs.drills.report import write_report

    doc = write_report(results, out, wall_s=time.monotonic() - t0, load_start=load0,
                       load_end=list(os.getloadavg()), interrupted=interrupted,
                       matrix=str(args.matrix or "gcs/drills/default.toml"), figures=not args.no_plots)
    print(f"gcs drills: {doc['passed']} passed, {doc['failed']} failed of {len(results)} drills in "
          f"{doc['wall_s']:.0f} s; report {out / 'report.md'}", flush=True)
    if interrupted:
        return 130
    return 0 if doc["failed"] == 0 and results else 1
