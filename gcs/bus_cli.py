"""Zenoh subcommands of ``gcs``: ``router``, ``watch``, ``cmd`` and ``drill``.

``add_parsers(subparsers)`` registers them on ``gcs``'s argparse subparsers (each sets ``func``);
``python -m gcs.bus_cli ...`` runs them on their own.

* ``gcs router [--listen tcp/127.0.0.1:7447] [--connect EP] [--allow-remote]``: prints one ready line,
  SIGINT/SIGTERM -> exit 0;
* ``gcs watch [--formation ID] [--connect EP] [--duration S] [--interval S]``: the live table (rich) on
  a terminal, a plain snapshot every interval otherwise; Ctrl-C -> exit 0;
* ``gcs cmd set-topology full|line`` (or ``--edges 2-3,3-4 --pinned 2``), ``gcs cmd isolate SYSID``,
  ``gcs cmd rejoin SYSID``;
* ``gcs drill link-loss --vehicle N --at S --duration S``, ``gcs drill fault --vehicle N --type
  constant|sincos|saturation|failure [--mu X | --mu-p X --mu-b Y] [--period S] [--at S] [--duration S]``,
  ``gcs drill clear --vehicle N`` (``--force`` to drill the leader);
* ``gcs credentials show|rotate|export ROLE DIR`` (:mod:`gcs.bus.auth`).

The Zenoh tools read the credentials the service created (``--credentials DIR``, default
``$XDG_CONFIG_HOME/frftc``), authenticate as the role of what they do (watch / operate / drill, or
``--role``) and verify that replies and samples carry the service's MAC; ``--no-auth`` talks to a
service run with ``bus.auth = false``. ``gcs router`` holds the same dictionary and rules.

Commands print the ground station's reply. Exit codes: 0 ok, 1 an error reply, no reply within
``--timeout`` (default 3 s) or a reply that is not from the service, 2 bad arguments or unusable
credentials (one message naming the option, no traceback).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import ValidationError

from gcs.bus import auth
from gcs.bus.settings import DEFAULT_ENDPOINT, BusConfigError
from protocol import keys
from protocol.messages import (
    ClearDrill,
    Command,
    DrillCmd,
    FaultDrill,
    IsolateCmd,
    LinkLossDrill,
    RejoinCmd,
    SetTopologyCmd,
    format_validation_error,
)

#: Table 2 of the paper: the sin^2/cos^2 fault uses amplitude 0.9 and T = 20 s.
SINCOS_DEFAULT_MU = 0.9
SINCOS_DEFAULT_PERIOD_S = 20.0


class UsageError(ValueError):
    """Bad command-line arguments (exit code 2)."""


def _err(prog: str, msg: str) -> None:
    print(f"{prog}: error: {msg}", file=sys.stderr, flush=True)


# --- router ------------------------------------------------------------------------------------------
def _cmd_router(args: argparse.Namespace) -> int:
    from gcs.bus.router import RouterError, run_router

    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    listen = args.listen or [DEFAULT_ENDPOINT]
    try:
        creds = None if args.no_auth else auth.ensure(args.credentials)[0]
    except auth.AuthError as exc:
        _err("gcs router", str(exc))
        return 2
    who = f", credentials {creds.path}" if creds is not None else ", NO AUTHENTICATION"
    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        run_router(listen, stop, connect=args.connect or [], allow_remote=args.allow_remote,
                   credentials=creds,
                   on_ready=lambda zid: print(f"gcs router: ready, listening on {', '.join(listen)} "
                                              f"(zid {zid}{who})", flush=True))
    except BusConfigError as exc:
        _err("gcs router", str(exc))
        return 2
    except RouterError as exc:
        _err("gcs router", str(exc))
        return 1
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    print("gcs router: stopped", flush=True)
    return 0


# --- watch -------------------------------------------------------------------------------------------
def _cmd_watch(args: argparse.Namespace) -> int:
    from gcs.watch import run_watch

    if args.duration is not None and args.duration <= 0:
        _err("gcs watch", f"--duration must be > 0 s, got {args.duration:g}")
        return 2
    if args.interval <= 0:
        _err("gcs watch", f"--interval must be > 0 s, got {args.interval:g}")
        return 2
    try:
        keys.validate_formation_id(args.formation)
        creds = None if args.no_auth else auth.load(args.credentials)
        return run_watch(formation_id=args.formation, connect=args.connect, duration_s=args.duration,
                         interval_s=args.interval, mode=args.mode, allow_remote=args.allow_remote,
                         max_events=args.events, credentials=creds, role=args.role)
    except auth.AuthError as exc:
        _err("gcs watch", str(exc))
        return 2
    except BusConfigError as exc:
        _err("gcs watch", str(exc))
        return 2
    except ValueError as exc:
        _err("gcs watch", f"--formation: {exc}")
        return 2


# --- cmd / drill ---------------------------------------------------------------------------------------
def _sysid(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a vehicle sysid (1..254), got {text!r}") from None
    if not keys.SYSID_MIN <= value <= keys.SYSID_MAX:
        raise argparse.ArgumentTypeError(f"sysid must lie in 1..254, got {value}")
    return value


def _edges(text: str) -> list[tuple[int, int]]:
    out = []
    for part in filter(None, text.replace(" ", "").split(",")):
        a, sep, b = part.partition("-")
        if not sep:
            raise argparse.ArgumentTypeError(f"edge {part!r}: expected A-B (e.g. 2-3,3-4)")
        out.append((_sysid(a), _sysid(b)))
    if not out:
        raise argparse.ArgumentTypeError("expected edges A-B,C-D")
    return out


def _sysids(text: str) -> list[int]:
    return [_sysid(p) for p in filter(None, text.replace(" ", "").split(","))]


def _build_topology(args: argparse.Namespace) -> Command:
    if args.preset is not None:
        if args.edges is not None or args.pinned is not None or args.name is not None:
            raise UsageError("give a preset (full|line) or --edges/--pinned [--name], not both")
        return SetTopologyCmd(preset=args.preset)
    if args.edges is None or args.pinned is None:
        raise UsageError("give a preset (full|line), or both --edges A-B,... and --pinned S,...")
    return SetTopologyCmd(edges=args.edges, pinned=args.pinned, name=args.name)


def _build_fault(args: argparse.Namespace) -> Command:
    if args.mu is not None and (args.mu_p is not None or args.mu_b is not None):
        raise UsageError("give --mu, or --mu-p and --mu-b, not both")
    mu_p = args.mu if args.mu is not None else args.mu_p
    mu_b = args.mu if args.mu is not None else args.mu_b
    period = args.period
    if args.type == "sincos":
        mu_p = SINCOS_DEFAULT_MU if mu_p is None else mu_p
        mu_b = SINCOS_DEFAULT_MU if mu_b is None else mu_b
        period = SINCOS_DEFAULT_PERIOD_S if period is None else period
    elif args.type == "constant" and (mu_p is None or mu_b is None):
        raise UsageError("--type constant needs --mu X (or both --mu-p and --mu-b)")
    elif args.type in ("failure", "saturation") and (mu_p is not None or mu_b is not None):
        raise UsageError(f"--type {args.type} takes no --mu/--mu-p/--mu-b")
    if period is not None and args.type != "sincos":
        raise UsageError("--period applies to --type sincos only")
    if (args.p_max is not None or args.beta_max is not None) and args.type != "saturation":
        raise UsageError("--p-max/--beta-max apply to --type saturation only")
    return DrillCmd(drill=FaultDrill(sysid=args.vehicle, type=args.type, mu_p=mu_p, mu_b=mu_b,
                                     period_s=period, p_max_n=args.p_max, beta_max_rad=args.beta_max,
                                     at_s=args.at, duration_s=args.duration), force=args.force or None)


#: Model field -> the option that sets it (error messages name what the user typed).
OPTION_OF = {"sysid": "--vehicle", "at_s": "--at", "duration_s": "--duration", "mu_p": "--mu-p",
             "mu_b": "--mu-b", "period_s": "--period", "p_max_n": "--p-max", "beta_max_rad": "--beta-max",
             "edges": "--edges", "pinned": "--pinned", "name": "--name"}


def _option_errors(exc: ValidationError) -> str:
    """A model's ValidationError in terms of the command-line options (one line)."""
    parts = []
    for err in exc.errors()[:3]:
        field = next((str(p) for p in reversed(err.get("loc", ())) if str(p) in OPTION_OF), None)
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        got = err.get("input")
        tail = "" if field is None or isinstance(got, dict | list) else f" (got {got!r})"
        parts.append(f"{OPTION_OF[field]}: {msg}{tail}" if field else msg)
    return "; ".join(parts) or format_validation_error(exc)


def build_command(args: argparse.Namespace) -> Command:
    """The command model for parsed ``cmd``/``drill`` arguments; UsageError / ValidationError."""
    what = args.what
    if what == "set-topology":
        return _build_topology(args)
    if what == "isolate":
        return IsolateCmd(sysid=args.sysid)
    if what == "rejoin":
        return RejoinCmd(sysid=args.sysid)
    if what == "link-loss":
        return DrillCmd(drill=LinkLossDrill(sysid=args.vehicle, at_s=args.at, duration_s=args.duration),
                        force=args.force or None)
    if what == "fault":
        return _build_fault(args)
    if what == "clear":
        return DrillCmd(drill=ClearDrill(sysid=args.vehicle))
    raise UsageError(f"unknown command {what!r}")


def _cmd_send(args: argparse.Namespace) -> int:
    from gcs.bus.client import NoAnswer, NotTheService, send_command

    prog = f"gcs {args.group} {args.what}"
    try:
        keys.validate_formation_id(args.formation)
        cmd = build_command(args)
    except UsageError as exc:
        _err(prog, str(exc))
        return 2
    except ValidationError as exc:
        _err(prog, _option_errors(exc))
        return 2
    except ValueError as exc:
        _err(prog, f"--formation: {exc}")
        return 2
    if args.timeout <= 0:
        _err(prog, f"--timeout must be > 0 s, got {args.timeout:g}")
        return 2
    try:
        reply = send_command(cmd, formation_id=args.formation, connect=args.connect, timeout_s=args.timeout,
                             allow_remote=args.allow_remote, auth=not args.no_auth,
                             credentials_dir=args.credentials, role=args.role)
    except (BusConfigError, auth.AuthError) as exc:
        _err(prog, str(exc))
        return 2
    except (NoAnswer, NotTheService) as exc:
        _err(prog, str(exc))
        return 1
    if args.json:
        print(reply.to_json().decode(), flush=True)
    elif reply.ok:
        detail = f" {json.dumps(reply.detail, sort_keys=True)}" if reply.detail else ""
        print(f"ok: {reply.cmd}{detail}", flush=True)
    if not reply.ok:
        _err(prog, f"the ground station refused it: {reply.error}")
        return 1
    return 0


# --- credentials ---------------------------------------------------------------------------------------
def _cmd_credentials(args: argparse.Namespace) -> int:
    prog = f"gcs credentials {args.what}"
    try:
        if args.what == "rotate":
            creds = auth.rotate(args.credentials)
            print(f"rotated: {creds.path} (and {creds.dictionary_path.name}); restart gcs serve and gcs "
                  "router to use them: the old passwords and key stop working then", flush=True)
            return 0
        creds = auth.load(args.credentials)
        if args.what == "export":
            copy = auth.export_role(creds, args.role, Path(args.out))
            print(f"exported role {args.role}: {copy.path} (mode 0600); give it with --credentials "
                  f"{copy.directory}", flush=True)
            return 0
    except auth.AuthError as exc:
        _err(prog, str(exc))
        return 2
    svc = creds.service
    print(f"credentials: {creds.path} (mode 0600), dictionary {creds.dictionary_path}", flush=True)
    print(f"users: {', '.join(sorted(creds.passwords))}; roles: "
          + "; ".join(f"{r}: {', '.join(v) or 'subscribe + config only'}"
                      for r, v in auth.ROLE_VERBS.items()), flush=True)
    if svc:
        print("last service start: " + ", ".join(f"{k} {v}" for k, v in sorted(svc.items())), flush=True)
    return 0


# --- parsers -------------------------------------------------------------------------------------------
def _auth_options(p: argparse.ArgumentParser, role: bool = True) -> None:
    p.add_argument("--credentials", metavar="DIR",
                   help=f"credentials directory (default {auth.default_dir()})")
    p.add_argument("--no-auth", action="store_true",
                   help="no credentials, nothing verified (a service run with bus.auth = false)")
    if role:
        p.add_argument("--role", choices=auth.ROLES, help="authenticate as this role (default: the role "
                       "of the command; watch for gcs watch)")


def _connection_options(p: argparse.ArgumentParser, with_timeout: bool = True) -> None:
    p.add_argument("--formation", default=keys.DEFAULT_FORMATION_ID, metavar="ID",
                   help=f"formation id (default {keys.DEFAULT_FORMATION_ID})")
    p.add_argument("--connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                   help=f"the ground station's peer or a router (default {DEFAULT_ENDPOINT})")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a non-loopback endpoint (the network rule refuses it otherwise)")
    _auth_options(p)
    if with_timeout:
        p.add_argument("--timeout", type=float, default=3.0, metavar="S", help="wait for the reply (3 s)")
        p.add_argument("--json", action="store_true", help="print the reply as JSON")


def add_parsers(subparsers: Any) -> None:
    """Register ``router``, ``watch``, ``cmd`` and ``drill`` on ``gcs``'s subparsers."""
    r = subparsers.add_parser("router", help="run a Zenoh router (multicast scouting off)")
    r.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"listen endpoint, repeatable (default {DEFAULT_ENDPOINT})")
    r.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join")
    r.add_argument("--allow-remote", action="store_true", help="allow non-loopback endpoints")
    _auth_options(r, role=False)
    r.set_defaults(func=_cmd_router)

    w = subparsers.add_parser("watch", help="live view of a formation over Zenoh")
    _connection_options(w, with_timeout=False)
    w.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    w.add_argument("--interval", type=float, default=1.0, metavar="S",
                   help="snapshot period when stdout is not a terminal (1 s)")
    w.add_argument("--events", type=int, default=8, metavar="N", help="events to show (8)")
    w.add_argument("--mode", choices=("client", "peer"), default="client", help="zenoh mode (client)")
    w.set_defaults(func=_cmd_watch)

    c = subparsers.add_parser("cmd", help="send a command to the ground station")
    csub = c.add_subparsers(dest="what", metavar="COMMAND")
    csub.required = True
    t = csub.add_parser("set-topology", help="apply the full or line topology, or an explicit graph")
    t.add_argument("preset", nargs="?", choices=("full", "line"))
    t.add_argument("--edges", type=_edges, metavar="A-B,...", help="explicit follower edges")
    t.add_argument("--pinned", type=_sysids, metavar="S,...", help="followers that hear the leader")
    t.add_argument("--name", help="name of the explicit graph")
    for verb, text in (("isolate", "take a vehicle out of the graph (failsafe mode)"),
                       ("rejoin", "bring a vehicle back into the graph")):
        v = csub.add_parser(verb, help=text)
        v.add_argument("sysid", type=_sysid)
    for sp in (t, *[csub.choices[v] for v in ("isolate", "rejoin")]):
        _connection_options(sp)
        sp.set_defaults(func=_cmd_send, group="cmd")

    d = subparsers.add_parser("drill", help="link-loss and fault drills")
    dsub = d.add_subparsers(dest="what", metavar="DRILL")
    dsub.required = True
    ll = dsub.add_parser("link-loss", help="a vehicle goes silent, then comes back by itself")
    ll.add_argument("--vehicle", type=_sysid, required=True, metavar="SYSID")
    ll.add_argument("--at", type=float, default=0.0, metavar="S", help="delay from now (0 s)")
    ll.add_argument("--duration", type=float, required=True, metavar="S", help="how long (0 < S <= 600)")
    f = dsub.add_parser("fault", help="an actuator fault (Tables 1/2)")
    f.add_argument("--vehicle", type=_sysid, required=True, metavar="SYSID")
    f.add_argument("--type", required=True, choices=("constant", "sincos", "saturation", "failure"))
    f.add_argument("--mu", type=float, help="fault rate of both channels (sincos: 0.9)")
    f.add_argument("--mu-p", type=float, help="thrust fault rate")
    f.add_argument("--mu-b", type=float, help="sideslip fault rate")
    f.add_argument("--period", type=float, metavar="S", help="sincos: T of sin^2(pi t / T) (20 s)")
    f.add_argument("--p-max", type=float, metavar="N", help="saturation: thrust bound (vehicle default 45)")
    f.add_argument("--beta-max", type=float, metavar="RAD", help="saturation: sideslip bound (default 1)")
    f.add_argument("--at", type=float, default=0.0, metavar="S", help="delay from now (0 s)")
    f.add_argument("--duration", type=float, default=None, metavar="S", help="how long (until clear)")
    cl = dsub.add_parser("clear", help="end every drill on a vehicle")
    cl.add_argument("--vehicle", type=_sysid, required=True, metavar="SYSID")
    for sp in (ll, f):
        sp.add_argument("--force", action="store_true", help="allow a drill on the leader")
    for sp in (ll, f, cl):
        _connection_options(sp)
        sp.set_defaults(func=_cmd_send, group="drill")

    k = subparsers.add_parser("credentials", help="the command plane's credentials (show, rotate, export)")
    ksub = k.add_subparsers(dest="what", metavar="ACTION")
    ksub.required = True
    show = ksub.add_parser("show", help="where the file is, its users and roles, the last service start")
    rot = ksub.add_parser("rotate", help="new passwords and service key (restart gcs serve afterwards)")
    exp = ksub.add_parser("export", help="a copy holding one role only, for another person")
    exp.add_argument("role", choices=auth.ROLES)
    exp.add_argument("out", metavar="DIR", help="directory of the copy (created, 0700)")
    for sp in (show, rot, exp):
        sp.add_argument("--credentials", metavar="DIR",
                        help=f"credentials directory (default {auth.default_dir()})")
        sp.set_defaults(func=_cmd_credentials)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs", description="Zenoh tools of the FRFTC ground station")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_parsers(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2)
        return int(exc.code) if isinstance(exc.code, int) else 2
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 0 if args.command in ("watch", "router") else 130


if __name__ == "__main__":
    raise SystemExit(main())
