"""``gcs`` console entry point (argparse subcommands).

* ``gcs synth [--json] [--paper-lmi] [--lambda-lo X --lambda-hi Y]`` - the FRFTC design;
* ``gcs offline table3 --out DIR [--no-plots]`` - Table 3 (md/csv/json) and the figures;
* ``gcs offline run SCENARIO.toml --out DIR [--no-plots] [--allow-unstable]`` - one scenario file.

Exit codes: 0 success, 1 design/solver failure or a diverged run, 2 usage, scenario-file, output
directory or gain-stability error (one message on stderr naming the file and the field, never a
traceback), checked before anything is simulated. Progress goes to stderr. New
subcommands (``gcs serve``) register with :func:`build_parser`'s subparsers.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

# Accepted ranges of the synthesis numbers, checked at the edge (argparse) so that inf, nan and
# absurd magnitudes get one usage message instead of an exception deep in the design. Eigenvalues
# of H: a valid graph of up to 200 followers has lambda in (0, ~400]; 1e-3..1e3 keeps the LMI's
# numbers within a few decades of each other. Rates: 1e-3 1/s is a 1000 s time constant (longer than
# any scenario); 1e4 rad/s is 60x the 50 Hz tick's Nyquist rate, far past anything a sampled loop
# can use. Within these, the pole disk's center - radius (the decay rate) stays representable.
_LAMBDA_RANGE = (1e-3, 1e3)
_RATE_RANGE = (1e-3, 1e4)


def _bounded_float(name: str, lo: float, hi: float, unit: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(x) and lo <= x <= hi):
            raise argparse.ArgumentTypeError(
                f"{name} must be a finite number in [{lo:g}, {hi:g}] {unit}, got {text}"
            )
        return x

    parse.__name__ = name  # argparse names the type in its messages
    return parse


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line (one message, exit 2); ``--help`` still prints the usage."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _progress(msg: str) -> None:
    print(f"[gcs] {msg}", file=sys.stderr, flush=True)


def _err(msg: str) -> None:
    print(f"gcs: error: {msg}", file=sys.stderr, flush=True)


# --- synth -------------------------------------------------------------------------------------
def _cmd_synth(args: argparse.Namespace) -> int:
    import numpy as np

    from gcs.control import model
    from gcs.control.design.design_cache import default_design
    from gcs.control.design.gain_bound import DEFAULT_GAIN_BOUND, GainBound
    from gcs.control.design.paper_lmi import diagnose_paper_lmi

    lo, hi = args.lambda_lo, args.lambda_hi
    if not (0 < lo < hi):
        _err(f"--lambda-lo/--lambda-hi must satisfy 0 < lo < hi, got {lo}, {hi}")
        return 2
    d = DEFAULT_GAIN_BOUND
    decay = d.center - d.radius if args.decay_rate is None else args.decay_rate
    fastest = d.center + d.radius if args.max_rate is None else args.max_rate
    if not (0 < decay < fastest):
        _err(f"--decay-rate/--max-rate must satisfy 0 < decay < max, got {decay:g}, {fastest:g}")
        return 2
    bound = GainBound.disk_from_rates(decay, fastest)
    plant = model.paper_plant()
    design, obs = default_design(plant, (lo, hi), bound)
    diag = diagnose_paper_lmi(plant, obs.L, [lo, hi]) if args.paper_lmi else None
    if args.json:
        doc: dict[str, Any] = dict(design.to_json())
        doc["L"] = np.asarray(obs.L).tolist()
        doc["observer_poles"] = [[float(np.real(p)), float(np.imag(p))] for p in obs.poles]
        doc["observer_method"] = obs.method
        if diag is not None:
            doc["paper_lmi"] = {"status": diag.status, "feasible": diag.feasible, "reason": diag.reason}
        from gcs.offline.table3 import dumps

        print(dumps(doc))
    else:
        print(f"FRFTC design on lambda in [{lo:g}, {hi:g}]: status {design.status}, ok {design.ok}")
        print(
            f"  gamma = {design.gamma:.6g}  (solve {design.stats.solve_time_s:.3f} s, {design.stats.solver})"
        )
        print(f"  gain bound: {design.gain_bound.description()}")
        print("  K =\n" + _indent(np.array2string(np.asarray(design.K), precision=5, suppress_small=True)))
        print(f"  observer ({obs.method}), poles [{', '.join(_fmt_pole(p) for p in obs.poles)}]")
        print("  L =\n" + _indent(np.array2string(np.asarray(obs.L), precision=5, suppress_small=True)))
        if diag is not None:
            print(f"Theorem 2 LMI (25) as printed: status {diag.status}, feasible {diag.feasible}")
            print(f"  reason: {diag.reason}")
    if design.status != "optimal" or not design.ok:
        _err(f"FRFTC synthesis not usable: status {design.status!r}, ok {design.ok}")
        return 1
    return 0


def _fmt_pole(p: complex) -> str:
    """A real pole as a real number (``-3``, not ``(-3+0j)``); a complex one as ``-1.2+3.4j``."""
    z = complex(p)
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{z.imag:+.6g}j"


def _indent(s: str) -> str:
    return "\n".join("    " + line for line in s.splitlines())


# --- offline -----------------------------------------------------------------------------------
def _out_dir(arg: str) -> Path | None:
    """Create ``--out`` and prove it is a writable directory before any work is done; ``None``
    (after one message) when it is not: a run must not end in an OSError after minutes of work."""
    out = Path(arg)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out, prefix=".gcs-write-check-"):
            pass
    except FileExistsError:
        _err(f"--out {out}: exists and is not a directory")
        return None
    except OSError as exc:
        _err(f"--out {out}: cannot create or write this directory: {exc.strerror or exc}")
        return None
    return out


def _report_rows(rows: Sequence[dict[str, Any]]) -> int:
    """Print one line per row; 1 (after one message) if a run diverged, else 0."""
    diverged = []
    for r in rows:
        if r.get("diverged_at_s") is not None:
            diverged.append(r)
            print(f"{r['method']:6s} {r['scenario']}: diverged at t = {r['diverged_at_s']:.2f} s, no ACE")
        else:
            print(f"{r['method']:6s} {r['scenario']}: ACE {r['ace']:.4g}")
    if diverged:
        names = ", ".join(f"{r['method']} {r['scenario']}" for r in diverged)
        _err(f"{len(diverged)} run(s) diverged ({names}); their numbers are null in the JSON")
        return 1
    return 0


def _cmd_table3(args: argparse.Namespace) -> int:
    from gcs.offline import table3
    from gcs.offline.checks import run_checked

    out = _out_dir(args.out)
    if out is None:
        return 2
    t0 = time.perf_counter()
    _progress("Table 3: 6 rows x {FRFTC, FLQR} in one batch")
    batches, rows = table3.run_table3(_progress)
    _progress(f"simulated in {time.perf_counter() - t0:.2f} s")
    files = table3.write_rows(out, rows)
    print(table3.to_markdown(rows))
    if not args.no_plots:
        from gcs.offline import plots

        figs = table3.figure_scenarios()
        _progress(f"figure runs: {', '.join(s.name for s in figs)}")
        fig_batches, _ = run_checked(figs, _progress)
        files += plots.plot_table3_figures(batches, fig_batches, out, _progress)
    _progress(f"wrote {len(files)} files to {out} in {time.perf_counter() - t0:.2f} s")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from gcs.offline import table3
    from gcs.offline.checks import UnstableGainError, run_checked
    from gcs.scenario.config import ScenarioFileError, load_scenario

    try:
        cfg = load_scenario(args.scenario)
    except ScenarioFileError as exc:
        _err(str(exc))
        return 2
    out = _out_dir(args.out)
    if out is None:
        return 2
    t0 = time.perf_counter()
    try:
        batches, rows = run_checked([cfg], _progress, allow_unstable=args.allow_unstable)
    except UnstableGainError as exc:
        _err(f"{args.scenario}: {exc}; refused (--allow-unstable simulates it anyway)")
        return 2
    except ValueError as exc:  # schedule / formation / topology errors found while building the runs
        _err(f"{args.scenario}: invalid scenario: {exc}")
        return 2
    except RuntimeError as exc:  # a design that failed (e.g. an infeasible lambda_interval)
        _err(f"{args.scenario}: {exc}")
        return 1
    files = [table3.write_result(out, rows, cfg)]
    rc = _report_rows(rows)
    if not args.no_plots:
        from gcs.offline import plots

        for b in batches:
            files += plots.plot_batch(b, out, _progress)
    _progress(f"wrote {len(files)} files to {out} in {time.perf_counter() - t0:.2f} s")
    return rc


# --- parser ------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from gcs.control.paper import LAMBDA_INTERVAL

    p = _Parser(prog="gcs", description="FRFTC fixed-wing formation ground station")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("synth", help="synthesize the FRFTC gain and the observer")
    s.add_argument("--json", action="store_true", help="print the design as JSON")
    s.add_argument("--paper-lmi", action="store_true", help="also diagnose Theorem 2's LMI as printed")
    lam = _bounded_float("lambda", *_LAMBDA_RANGE, "(eigenvalue of H)")
    rate = _bounded_float("rate", *_RATE_RANGE, "1/s")
    lam_lo, lam_hi = LAMBDA_INTERVAL
    s.add_argument("--lambda-lo", type=lam, default=lam_lo, metavar="X",
                   help=f"lower end of lambda ({lam_lo})")
    s.add_argument("--lambda-hi", type=lam, default=lam_hi, metavar="Y",
                   help=f"upper end of lambda ({lam_hi})")
    s.add_argument("--decay-rate", type=rate, default=None, metavar="R",
                   help="gain bound: closed-loop decay rate > R 1/s (default 0.1)")
    s.add_argument("--max-rate", type=rate, default=None, metavar="R",
                   help="gain bound: closed-loop poles within R rad/s (default 24); a wider lambda "
                        "interval needs a slower decay and/or a faster bound")
    s.set_defaults(func=_cmd_synth)

    o = sub.add_parser("offline", help="offline numerical simulation (section IV)")
    osub = o.add_subparsers(dest="offline_command", metavar="SUBCOMMAND")
    osub.required = True
    t = osub.add_parser("table3", help="run Table 3 (12 runs) and the figure scenarios")
    t.add_argument("--out", required=True, help="output directory")
    t.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    t.set_defaults(func=_cmd_table3)
    r = osub.add_parser("run", help="run one scenario TOML file")
    r.add_argument("scenario", help="scenario file (TOML)")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    r.add_argument("--allow-unstable", action="store_true",
                   help="simulate a gain that fails the stability check on the visited topologies "
                        "(a diverging run is reported, exit 1)")
    r.set_defaults(func=_cmd_run)

    from gcs import (  # the live subcommands: serve, compare, router, watch, cmd, drill
        bus_cli,
        demo,
        serve_cli,
    )

    serve_cli.add_parsers(sub)
    bus_cli.add_parsers(sub)
    demo.add_demo_parser(sub)
    from gcs.drills.cli import add_parser as add_drills_parser

    add_drills_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or usage error (2)
        return int(exc.code) if isinstance(exc.code, int) else 2
    try:
        rc = int(args.func(args))
        sys.stdout.flush()  # inside the try: a closed pipe surfaces here, not at interpreter exit
        return rc
    except KeyboardInterrupt:
        _err("interrupted")
        return 130
    except BrokenPipeError:  # `gcs synth | head`: the reader left; no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    raise SystemExit(main())
