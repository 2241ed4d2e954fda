"""``gcs serve`` and ``gcs compare``: the live ground station on the command line.

    gcs serve [--config gcs/serve_example.toml] [--listen 127.0.0.1:14550] [--no-forward] [--reacquire]
    gcs compare gcs/scenarios/live_transient.toml [--json]

Exit codes: 0 a clean stop (SIGINT/SIGTERM or the end of ``--duration``; also when the report or a log
could not be written: the run itself was fine, the error says what was lost), 1 a runtime failure (a
port taken, vehicles not found at start-up), 2 bad options or a bad config file (one message naming
the field), the zenoh listen endpoint taken, or unusable credentials.

``serve`` writes its lines and its log records through :class:`gcs.service.output.LineOutput` (a
bounded queue and a writer thread): a stdout or stderr nobody reads costs dropped lines, never a
blocked tick.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the service pulls in cvxpy: imported when a command runs, so `gcs --help` stays fast
    from gcs.service.config import ServeConfig
    from gcs.service.runner import LiveService

__all__ = ["add_parsers", "main", "run_serve"]

EXIT_RUNTIME = 1
EXIT_USAGE = 2


def _err(msg: str) -> None:
    print(f"gcs: error: {msg}", file=sys.stderr, flush=True)


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML config (see gcs/serve_example.toml)")
    p.add_argument("--listen", metavar="HOST:PORT", help="where vehicles stream to (default 127.0.0.1:14550)")
    p.add_argument("--forward", metavar="HOST:PORT", help="mirror the fleet to a MAVLink tool here "
                   "(default 127.0.0.1:14551)")
    p.add_argument("--no-forward", action="store_true", help="no forwarding port")
    p.add_argument("--tlog-dir", metavar="DIR", help="write the session tlog here (default logs/)")
    p.add_argument("--no-tlog", action="store_true", help="no tlog")
    p.add_argument("--signing-key", metavar="FILE", help="fleet signing key file (as vehicle-sim's)")
    p.add_argument("--reacquire", action="store_true", default=None,
                   help="take vehicles in LOITER/RTL/MANUAL back to GUIDED at start-up and on a rejoin")
    p.add_argument("--allow-remote", action="store_true", default=None,
                   help="allow non-loopback addresses (network rule: loopback only by default)")
    p.add_argument("--rate", type=float, metavar="HZ", help="control tick rate (default 50)")
    p.add_argument("--topology", choices=["full", "line"], help="start topology (default full)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of formation flight")
    p.add_argument("--report", metavar="FILE", help="write the run's figures (ticks, lateness, ACE) as JSON")
    p.add_argument("--formation-id", metavar="ID", help="Zenoh keys formation/<ID>/... (default frftc)")
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="zenoh listen endpoint (repeatable; default tcp/127.0.0.1:7447, none with "
                        "--zenoh-connect)")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="join a zenoh router (gcs router), e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-mode", choices=["peer", "client"], help="zenoh session mode (default peer)")
    p.add_argument("--no-zenoh", action="store_true", help="no Zenoh bus (events go to the event log only)")
    p.add_argument("--credentials", metavar="DIR", help="the command plane's credentials directory "
                   "(created on first start; default $XDG_CONFIG_HOME/frftc)")
    p.add_argument("--event-log", metavar="FILE", help="append every event here, JSONL "
                   "(default logs/events.jsonl)")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    link: dict[str, Any] = {"listen": args.listen, "forward": args.forward, "tlog_dir": args.tlog_dir,
                            "signing_key": args.signing_key, "allow_remote": args.allow_remote}
    ov: dict[str, Any] = {"link": link, "fleet": {"reacquire": args.reacquire},
                          "control": {"rate_hz": args.rate, "topology": args.topology},
                          "formation_id": args.formation_id,
                          "bus": {"listen": args.zenoh_listen, "connect": args.zenoh_connect,
                                  "mode": args.zenoh_mode, "credentials_dir": args.credentials},
                          "security": {"event_log": args.event_log}}
    return ov


def _post(cfg: ServeConfig, args: argparse.Namespace) -> ServeConfig:
    """Options that unset a field (None cannot be an override)."""
    upd: dict[str, Any] = {}
    if args.no_forward:
        upd["forward"] = None
    if args.no_tlog:
        upd["tlog_dir"] = None
    if upd:
        cfg = cfg.model_copy(update={"link": cfg.link.model_copy(update=upd)})
    if args.no_zenoh:
        cfg = cfg.model_copy(update={"bus": cfg.bus.model_copy(update={"enabled": False})})
    return cfg


def _tlog_path(cfg: ServeConfig) -> Path | None:
    if cfg.link.tlog_dir is None:
        return None
    return Path(cfg.link.tlog_dir) / time.strftime("gcs-%Y%m%d-%H%M%S.tlog")


def _check_duration(value: float | None) -> None:
    import math

    from gcs.service.config import ServeConfigError

    if value is not None and not (math.isfinite(value) and value > 0):
        raise ServeConfigError(f"--duration must be a positive number of seconds, got {value}")


async def _run_with_signals(service: LiveService) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        return await service.run(stop)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def run_serve(args: argparse.Namespace) -> int:
    from gcs.service.output import LineOutput, LineOutputHandler

    out = LineOutput(sys.stdout, name="stdout")
    err_out = LineOutput(sys.stderr, name="stderr")
    handler = LineOutputHandler(err_out)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=args.log_level, handlers=[handler], force=True)
    try:
        return _serve(args, out)
    finally:
        out.close()
        err_out.close()


def _serve(args: argparse.Namespace, out: Any) -> int:
    from gcs.links.fleet_link import FleetLinkError
    from gcs.service.config import ServeConfigError, load_serve_config
    from gcs.service.runner import LiveService, ServiceError
    from protocol.link import SigningKeyError, load_key_file

    try:
        _check_duration(args.duration)
        cfg = _post(load_serve_config(args.config, _overrides(args)), args)
        key = load_key_file(cfg.link.signing_key) if cfg.link.signing_key else None
    except (ServeConfigError, SigningKeyError) as exc:
        _err(str(exc))
        return EXIT_USAGE
    try:
        service = LiveService(cfg, signing_key=key, duration_s=args.duration, tlog_path=_tlog_path(cfg),
                              say=out.say)
    except (ValueError, RuntimeError) as exc:
        _err(f"cannot set up the formation: {exc}")
        return EXIT_USAGE
    from gcs.bus import AuthError, BusStartError

    try:
        code = asyncio.run(_run_with_signals(service))
    except (FleetLinkError, ServiceError) as exc:
        _err(str(exc))
        code = EXIT_RUNTIME
    except (BusStartError, AuthError) as exc:  # the zenoh endpoint taken, unusable credentials
        _err(str(exc))
        return EXIT_USAGE
    result = service.result()
    result["output_dropped_lines"] = out.dropped
    out.say(f"gcs: stopped: {result['ticks']} ticks, late {result['late_ticks']}, lateness p99 "
            f"{result.get('lateness_p99_ms', 0.0):.2f} ms")
    if args.report:
        try:
            write_report(Path(args.report), result)
        except OSError as exc:  # the flight was fine: say what was lost, keep its exit code
            _err(f"cannot write the report {args.report}: {exc.strerror or exc}")
    return code


def write_report(path: Path, result: dict[str, Any], *, opener: Any = None) -> None:
    """The report as JSON, written to a temporary file and renamed: a full disk leaves no torn report
    (OSError to the caller). ``opener``: injected in tests (a writer that raises ENOSPC)."""
    tmp = path.with_name(path.name + ".tmp")
    text = json.dumps(result, indent=2) + "\n"
    try:
        with (opener or open)(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        tmp.replace(path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def add_parsers(sub: Any) -> None:
    """Register ``serve`` and ``compare`` on an argparse subparsers object."""
    p = sub.add_parser("serve", help="the live ground station: fly the fleet in formation over MAVLink")
    add_serve_arguments(p)
    p.set_defaults(func=run_serve)
    c = sub.add_parser("compare", help="fly a scenario live on a loopback fleet and offline; compare ACE")
    c.add_argument("scenario", metavar="SCENARIO.toml", help="a scenario file (gcs/scenarios/)")
    c.add_argument("--json", action="store_true", help="print the comparison as JSON")
    c.add_argument("--keep", metavar="DIR", help="keep the fleet file, logs and tlog here")
    c.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    c.set_defaults(func=_run_compare)


def _run_compare(args: argparse.Namespace) -> int:
    from gcs.compare import run_compare

    return run_compare(args)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gcs")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
