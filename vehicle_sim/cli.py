"""``vehicle-sim``: run a fleet of simulated ArduPlane-like vehicles, one MAVLink UDP port each.

Example::

    vehicle-sim --count 5 --base-port 14561 --out 127.0.0.1:14550
    vehicle-sim --config vehicle_sim/fleet_example.toml --duration 60

Vehicles start in the paper's line formation at the operating point (10*pi m/s), armed, in GUIDED,
ready for setpoints. One start-up line per vehicle names its sysid and ports; a short stats line
(scheduler figures and fleet totals, :func:`stats_line`) is printed on exit. SIGINT/SIGTERM stop
cleanly (exit 0); SIGUSR1 restores every cut link (``SIM_LINK_CUT = 0``). Bad arguments or a bad
fleet file: a message naming the field, exit 2.
Command-line values override the fleet file's.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from protocol.link.signing import SigningKeyError, key_file_is_private, load_key_file
from vehicle_sim.config import ConfigError, FleetConfig, build_config, read_fleet_file
from vehicle_sim.endpoint.stats import FleetStats
from vehicle_sim.fleet import Fleet, FleetError

PROG = "vehicle-sim"
EXIT_USAGE = 2
EXIT_RUNTIME = 1

log = logging.getLogger("vehicle_sim.cli")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Simulated fixed-wing fleet speaking MAVLink 2 over UDP (one port per vehicle).",
    )
    p.add_argument("--config", metavar="FILE", help="fleet file (TOML); see vehicle_sim/fleet_example.toml")
    p.add_argument("--count", type=int, help="number of vehicles (sysid 1..N)")
    p.add_argument("--base-port", type=int, help="UDP port of sysid 1 (sysid i: base+i-1); 0 = ephemeral")
    p.add_argument("--out", action="append", metavar="HOST:PORT",
                   help="stream every vehicle to this address (repeatable; default 127.0.0.1:14550)")
    p.add_argument("--no-out", action="store_true", help="no --out at all: only answer peers")
    p.add_argument("--bind", metavar="HOST", help="address the vehicle ports bind (default 127.0.0.1)")
    p.add_argument("--allow-remote", action="store_true", default=None,
                   help="allow non-loopback --bind/--out (off by default: loopback only)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file: 32 raw bytes, 64 hex chars, or a passphrase "
                        "(SHA-256, as MAVProxy's 'signing setup')")
    p.add_argument("--signing-strict", action="store_true", default=None,
                   help="with a key, reject every unsigned frame (default: only commands/setpoints)")
    p.add_argument("--physics-hz", type=float, help="physics rate (default 100)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--control-port", type=int, metavar="PORT",
                   help="loopback text control port (restore/cut/set/get/stats); 0 = ephemeral")
    p.add_argument("--fleet-id", help="seeds the AUTOPILOT_VERSION uids (default 'frftc')")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                   help="log level on stderr (default WARNING)")
    return p


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    outs: list[str] | None = args.out
    if args.no_out:
        outs = []
    return {
        "count": args.count,
        "base_port": args.base_port,
        "outs": outs,
        "bind": args.bind,
        "allow_remote": args.allow_remote,
        "signing_key": args.signing_key,
        "signing_strict": args.signing_strict,
        "physics_hz": args.physics_hz,
        "duration_s": args.duration,
        "control_port": args.control_port,
        "fleet_id": args.fleet_id,
    }


def load_config(args: argparse.Namespace) -> tuple[FleetConfig, Path | None]:
    """Fleet file (if any) + command-line overrides -> validated config; ConfigError names the field."""
    raw: dict[str, Any] = {}
    base_dir: Path | None = None
    source = "arguments"
    if args.config:
        raw = read_fleet_file(args.config)
        base_dir = Path(args.config).resolve().parent
        source = str(args.config)
    cfg = build_config(raw, _overrides(args), source=source)
    return cfg, base_dir


def startup_lines(fleet: Fleet) -> list[str]:
    cfg = fleet.config
    outs = ", ".join(f"{h}:{p}" for h, p in cfg.out_addresses()) or "(no outs)"
    lines = [
        f"vehicle {i}: sysid {sysid} udp {cfg.bind}:{port} -> {outs}"
        for i, (sysid, port) in enumerate(zip(fleet.sysids, fleet.ports, strict=True), start=1)
    ]
    if fleet.control_port is not None:
        lines.append(f"control: udp 127.0.0.1:{fleet.control_port}")
    n = len(fleet.sysids)
    lines.append(
        f"fleet ready: {n} vehicle{'' if n == 1 else 's'}, physics {cfg.physics_hz:g} Hz, "
        f"signing {'on' if fleet.signing_key else 'off'}"
    )
    return lines


def stats_line(stats: FleetStats) -> str:
    """The exit line: the scheduler's figures and fleet totals, one short line whatever the fleet size
    (per-vehicle counters: the control port's ``stats``, or ``--log-level INFO``)."""
    vs = stats.vehicles.values()
    rx = sum(v.rx_messages for v in vs)
    tx = sum(v.tx_messages for v in vs)
    rejected = sum(v.rx_rejected for v in vs)
    errors = sum(v.handler_errors + v.step_errors for v in vs)
    return (f"stats: steps={stats.steps} late={stats.late_steps} skipped={stats.skipped_steps}"
            f" max_lag={stats.max_lag_s * 1e3:.1f}ms rx={rx} tx={tx} rejected={rejected} errors={errors}")


async def run_fleet(cfg: FleetConfig, key: bytes | None) -> int:
    fleet = Fleet(cfg, signing_key=key)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    if hasattr(signal, "SIGUSR1"):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signal.SIGUSR1, fleet.restore_links)
            installed.append(signal.SIGUSR1)

    def _ready(f: Fleet) -> None:
        for line in startup_lines(f):
            _say(line)

    try:
        stats = await fleet.run(stop, on_ready=_ready)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
    _say(stats_line(stats))
    return 0


def _say(line: str) -> None:
    """Print to stdout; a reader that went away (``| head``) must not stop the fleet."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # exits 2 with a usage message on bad arguments
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg, base_dir = load_config(args)
        key_path = cfg.signing_key_path(base_dir if args.signing_key is None else None)
        key = load_key_file(key_path) if key_path is not None else None
    except (ConfigError, SigningKeyError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if key_path is not None and not key_file_is_private(key_path):
        log.warning("signing key file %s is readable by group/others", key_path)
    try:
        return asyncio.run(run_fleet(cfg, key))
    except FleetError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:  # a signal before the handlers were installed
        return 0


if __name__ == "__main__":
    sys.exit(main())
