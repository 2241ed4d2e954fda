"""``gcs`` console entry point (argparse subcommands).

* ``gcs synth [--json] [--paper-lmi] [--lambda-lo X --lambda-hi Y]`` - the FRFTC design;
* ``gcs offline table3 --out DIR [--no-plots]`` - Table 3 (md/csv/json) and the figures;
* ``gcs offline run SCENARIO.toml --out DIR [--no-plots]`` - one scenario file.

Exit codes: 0 success, 1 design/solver failure, 2 usage or scenario-file error (one message on
stderr naming the file and the field, never a traceback). Progress goes to stderr. New
subcommands (``gcs serve``) register with :func:`build_parser`'s subparsers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _progress(msg: str) -> None:
    print(f"[gcs] {msg}", file=sys.stderr, flush=True)


def _err(msg: str) -> None:
    print(f"gcs: error: {msg}", file=sys.stderr, flush=True)


# --- synth -------------------------------------------------------------------------------------
def _cmd_synth(args: argparse.Namespace) -> int:
    import numpy as np

    from gcs.control import model
    from gcs.control.design_cache import default_design
    from gcs.control.gain_bound import DEFAULT_GAIN_BOUND, GainBound
    from gcs.control.paper_lmi import diagnose_paper_lmi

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
        print(json.dumps(doc, indent=2))
    else:
        print(f"FRFTC design on lambda in [{lo:g}, {hi:g}]: status {design.status}, ok {design.ok}")
        print(
            f"  gamma = {design.gamma:.6g}  (solve {design.stats.solve_time_s:.3f} s, {design.stats.solver})"
        )
        print(f"  gain bound: {design.gain_bound.description()}")
        print("  K =\n" + _indent(np.array2string(np.asarray(design.K), precision=5, suppress_small=True)))
        print(f"  observer ({obs.method}), poles {[complex(p) for p in obs.poles]}")
        print("  L =\n" + _indent(np.array2string(np.asarray(obs.L), precision=5, suppress_small=True)))
        if diag is not None:
            print(f"Theorem 2 LMI (25) as printed: status {diag.status}, feasible {diag.feasible}")
            print(f"  reason: {diag.reason}")
    if design.status != "optimal" or not design.ok:
        _err(f"FRFTC synthesis not usable: status {design.status!r}, ok {design.ok}")
        return 1
    return 0


def _indent(s: str) -> str:
    return "\n".join("    " + line for line in s.splitlines())


# --- offline -----------------------------------------------------------------------------------
def _cmd_table3(args: argparse.Namespace) -> int:
    from gcs.offline import table3

    out = Path(args.out)
    t0 = time.perf_counter()
    _progress("Table 3: 6 rows x {FRFTC, FLQR} in one batch")
    batches, rows = table3.run_table3(_progress)
    _progress(f"simulated in {time.perf_counter() - t0:.2f} s")
    files = table3.write_rows(out, rows)
    print(table3.to_markdown(rows))
    if not args.no_plots:
        from gcs.offline import plots
        from gcs.offline.simulator import run_scenarios

        figs = table3.figure_scenarios()
        _progress(f"figure runs: {', '.join(s.name for s in figs)}")
        fig_batches = run_scenarios(figs, _progress)
        for b in batches:
            files += plots.plot_batch(b, out, _progress, methods=("FRFTC",))
        for b in fig_batches:
            files += plots.plot_batch(b, out, _progress)
    _progress(f"wrote {len(files)} files to {out} in {time.perf_counter() - t0:.2f} s")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from gcs.offline import table3
    from gcs.offline.config import ScenarioFileError, load_scenario
    from gcs.offline.simulator import rows_of, run_scenarios

    try:
        cfg = load_scenario(args.scenario)
        t0 = time.perf_counter()
        batches = run_scenarios([cfg], _progress)
    except ScenarioFileError as exc:
        _err(str(exc))
        return 2
    except ValueError as exc:  # schedule / formation / topology errors found while building the runs
        _err(f"{args.scenario}: invalid scenario: {exc}")
        return 2
    rows = rows_of(batches)
    out = Path(args.out)
    files = [table3.write_result(out, rows, cfg)]
    for r in rows:
        print(f"{r['method']:6s} {r['scenario']}: ACE {r['ace']:.4g}")
    if not args.no_plots:
        from gcs.offline import plots

        for b in batches:
            files += plots.plot_batch(b, out, _progress)
    _progress(f"wrote {len(files)} files to {out} in {time.perf_counter() - t0:.2f} s")
    return 0


# --- parser ------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from gcs.control.paper import LAMBDA_INTERVAL

    p = argparse.ArgumentParser(prog="gcs", description="FRFTC fixed-wing formation ground station")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("synth", help="synthesize the FRFTC gain and the observer")
    s.add_argument("--json", action="store_true", help="print the design as JSON")
    s.add_argument("--paper-lmi", action="store_true", help="also diagnose Theorem 2's LMI as printed")
    lam_lo, lam_hi = LAMBDA_INTERVAL
    s.add_argument("--lambda-lo", type=float, default=lam_lo, metavar="X",
                   help=f"lower end of lambda ({lam_lo})")
    s.add_argument("--lambda-hi", type=float, default=lam_hi, metavar="Y",
                   help=f"upper end of lambda ({lam_hi})")
    s.add_argument("--decay-rate", type=float, default=None, metavar="R",
                   help="gain bound: closed-loop decay rate > R 1/s (default 0.1)")
    s.add_argument("--max-rate", type=float, default=None, metavar="R",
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
    r.set_defaults(func=_cmd_run)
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
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    raise SystemExit(main())
