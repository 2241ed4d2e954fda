"""``gcs demo``: the live drill a user runs first (``make demo``).

A 5-vehicle ``vehicle-sim`` fleet on loopback, ``gcs serve`` in this process flying the FRFTC
formation on the 200 m circle with the Fig. 15 security schema and the Zenoh bus, and two drills sent
over Zenoh as ``gcs drill`` sends them:

1. Fig. 13: at ``--cut-at`` s, UAV 4 (sysid 5) loses its link for ``--cut-for`` s (its
   ``SIM_LINK_CUT_S``). The service detects the loss, rewires the graph around it, the other followers
   hold their slots; UAV 4 falls back to LOITER by itself (GUID_TIMEOUT), and rejoins when its link has
   been back for ``rejoin_after_s``.
2. Fig. 14: at ``--fail-at`` s, UAV 4's actuators fail (``SIM_FLT_TYPE`` 3, mu = 1). Its error
   dominates the ACE; the schema isolates it (cuts its edges, commands LOITER) and the rest recovers.

It ends by itself after ``--duration`` s and writes ``--out`` (default ``demo-out/``): ``report.json``
(``events``, ``ace_timeline``, ``link_loss``, ``checks``), ``events.jsonl``, the session tlog, the fleet's
output (``fleet.stdout``, ``fleet.stderr``) and PNG plots (trajectories, errors, ACE with the decisions
marked); stdout gets a short summary.
Exit 0 when every check passed, 1 when one failed (the summary says which), 2 on bad options.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["add_demo_parser", "run_demo"]

LEADER, FOLLOWERS = 1, (2, 3, 4, 5)
DRILL_SYSID = 5  # the paper's UAV 4 (UAV 0 is the leader, sysid 1)
HOLD_M = 5.0  # the other followers stay within this of their slots


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def add_demo_parser(sub: Any) -> None:
    p = sub.add_parser("demo", help="the live drill: formation, link loss (Fig. 13), failure (Fig. 14)")
    p.add_argument("--out", default="demo-out", metavar="DIR", help="output directory (demo-out)")
    p.add_argument("--zenoh-listen", metavar="ENDPOINT",
                   help="the service's zenoh endpoint (default: a free tcp/127.0.0.1 port)")
    p.add_argument("--cut-at", type=float, default=15.0, metavar="S", help="link-loss drill start (15 s)")
    p.add_argument("--cut-for", type=float, default=8.0, metavar="S", help="link-loss duration (8 s)")
    p.add_argument("--fail-at", type=float, default=62.0, metavar="S", help="failure drill start (62 s)")
    p.add_argument("--duration", type=float, default=90.0, metavar="S", help="formation flight (90 s)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run_demo)


def _check_times(a: argparse.Namespace) -> str | None:
    vals = {"--cut-at": a.cut_at, "--cut-for": a.cut_for, "--fail-at": a.fail_at, "--duration": a.duration}
    for name, v in vals.items():
        if not (math.isfinite(v) and 0.0 < v <= 600.0):
            return f"{name} must be in (0, 600] s, got {v}"
    from gcs.service.config import SecuritySection

    sec = SecuritySection.model_validate({})  # the shipped defaults: the demo has no tuning of its own
    settle = sec.rejoin_after_s + sec.ace_holdoff_s + sec.ace_window_s
    if not a.cut_at + a.cut_for + settle <= a.fail_at < a.duration - 10.0:
        return (f"the drills need --cut-at + --cut-for + {settle:g} <= --fail-at < --duration - 10 "
                "(time to rejoin and converge before the failure, and to recover after it)")
    return None


def run_demo(args: argparse.Namespace) -> int:
    err = _check_times(args)
    if err is not None:
        print(f"gcs demo: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        print(f"gcs demo: error: cannot write to {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    for stale in ("events.jsonl", "report.json"):
        (out / stale).unlink(missing_ok=True)
    endpoint = args.zenoh_listen or f"tcp/127.0.0.1:{_free_tcp_port()}"
    from gcs.links.fleet_link import FleetLinkError
    from gcs.service.runner import ServiceError

    try:
        report, arrays = asyncio.run(_demo(args, out, endpoint))
    except (ServiceError, FleetLinkError, ValueError) as exc:
        print(f"gcs demo: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("gcs demo: interrupted", file=sys.stderr)
        return 130
    (out / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    if not args.no_plots:
        from gcs.demo_plots import write_demo_plots

        write_demo_plots(out, arrays, report["sysids"], report["ace_timeline"], report["ace_threshold"],
                         report["events"])
    _summary(report, out)
    return 0 if all(c["ok"] for c in report["checks"].values()) else 1


async def _demo(args: argparse.Namespace, out: Path, endpoint: str
                ) -> tuple[dict[str, Any], dict[str, Any]]:
    from gcs.service.config import build_serve_config
    from gcs.service.harness import fly_with_fleet
    from gcs.service.runner import LiveService

    cfg = build_serve_config({
        "formation_id": "demo",
        "link": {"listen": "127.0.0.1:0", "forward": None, "tlog_dir": str(out)},
        "fleet": {"leader": LEADER, "followers": list(FOLLOWERS), "reacquire": True},
        "status": {"interval_s": 10.0},
        # the shipped security defaults: a rejoining vehicle is pinned to the leader only until it is
        # near its slot, and out of the ACE rule while its window holds the approach
        "security": {"event_log": str(out / "events.jsonl")},
        "bus": {"listen": [endpoint]},
    }, source="demo")
    say: Callable[[str], None] = lambda line: print(line, flush=True)  # noqa: E731
    service = LiveService(cfg, duration_s=args.duration, tlog_path=out / "demo.tlog", say=say)
    modes: list[tuple[float, int, str]] = []
    last_mode: dict[int, str] = {}

    def track_modes(snap: Any) -> None:
        for v in snap.vehicles:
            if last_mode.get(v.sysid) != v.mode:
                last_mode[v.sysid] = v.mode
                modes.append((snap.t_s, v.sysid, v.mode))

    service.hooks.append(track_modes)
    replies: list[dict[str, Any]] = []
    script = _drill_script(args, endpoint, cfg.formation_id, replies, say)
    t0 = time.monotonic()
    await fly_with_fleet(service, lambda port: ["--count", str(1 + len(FOLLOWERS)), "--base-port", "0",
                                                "--out", f"127.0.0.1:{port}"], out, during=script)
    return _report(service, args, modes, replies, time.monotonic() - t0)


def _drill_script(args: argparse.Namespace, endpoint: str, fid: str, replies: list[dict[str, Any]],
                  say: Callable[[str], None]) -> Callable[[Any], Any]:
    from gcs.bus.client import NoAnswer, send_command
    from protocol.commands import DrillCmd, FaultDrill, LinkLossDrill

    plan = [
        (args.cut_at, DrillCmd(drill=LinkLossDrill(sysid=DRILL_SYSID, duration_s=args.cut_for)),
         f"link-loss drill: UAV 4 (sysid {DRILL_SYSID}) silent for {args.cut_for:g} s"),
        (args.fail_at, DrillCmd(drill=FaultDrill(sysid=DRILL_SYSID, type="failure")),
         f"failure drill: UAV 4 (sysid {DRILL_SYSID}) actuators fail (mu = 1)"),
    ]

    async def script(svc: Any) -> None:
        while svc.t0_mono is None:
            await asyncio.sleep(0.05)
        for at_s, cmd, label in plan:
            await asyncio.sleep(max(0.0, at_s - svc.service_time_s()))
            sent = svc.service_time_s()
            try:
                reply = await asyncio.to_thread(send_command, cmd, formation_id=fid, connect=endpoint,
                                                timeout_s=5.0)
                ok, error = reply.ok, reply.error
            except NoAnswer as exc:
                ok, error = False, str(exc)
            replies.append({"t_s": sent, "command": json.loads(cmd.to_json()), "ok": ok, "error": error})
            say(f"demo t={sent:.1f}s: {label} -> " + ("accepted" if ok else f"REFUSED: {error}"))

    return script


def _errors_in(arrays: dict[str, Any], t_lo: float, t_hi: float, cols: list[int]) -> float:
    import numpy as np

    t = arrays["t"]
    sel = (t >= t_lo) & (t <= t_hi)
    if not sel.any():
        return math.nan
    e = arrays["error"][sel][:, cols, :]
    return float(np.hypot(e[..., 0], e[..., 1]).max())


def _worst_in(arrays: dict[str, Any], t_lo: float, t_hi: float,
              cols: list[int]) -> tuple[float | None, int | None]:
    """(time s, UAV index) of the largest error of ``cols`` on [t_lo, t_hi] (None, None: no sample)."""
    import numpy as np

    t = arrays["t"]
    sel = np.flatnonzero((t >= t_lo) & (t <= t_hi))
    if not sel.size:
        return None, None
    e = arrays["error"][sel][:, cols, :]
    mag = np.hypot(e[..., 0], e[..., 1])
    k, j = np.unravel_index(int(np.argmax(mag)), mag.shape)
    return float(t[sel[k]]), int(cols[j])


def _report(service: Any, args: argparse.Namespace, modes: list[tuple[float, int, str]],
            replies: list[dict[str, Any]], wall_s: float) -> tuple[dict[str, Any], dict[str, Any]]:
    bridge = service.bridge
    events = [ev.to_dict() for ev in bridge.events] if bridge is not None else []
    arrays = service.recorder.arrays()
    sysids = list(service.cfg.fleet.sysids)
    others = [sysids.index(s) for s in FOLLOWERS if s != DRILL_SYSID]
    losses = [dict(r.to_dict(), uav=sysids.index(r.sysid)) for r in (bridge.link_losses if bridge else [])]
    drill_loss = next((r for r in losses if r["sysid"] == DRILL_SYSID and r["drill"]), None)

    def first(kind: str, after: float) -> dict[str, Any] | None:
        return next((e for e in events if e["kind"] == kind and e.get("sysid") == DRILL_SYSID
                     and e["t_s"] >= after), None)

    rejoin = first("rejoin", args.cut_at) or first("link_restored", args.cut_at)
    complete = first("rejoin_complete", args.cut_at) or first("link_restored", args.cut_at)
    isolate = first("isolate", args.fail_at)
    loiter = next((t for t, s, m in modes if s == DRILL_SYSID and m == "LOITER" and args.cut_at <= t), None)
    t_end = float(arrays["t"][-1]) if arrays["t"].size else 0.0
    hold_cut = _errors_in(arrays, args.cut_at, args.cut_at + args.cut_for, others)
    recovered = _errors_in(arrays, t_end - 5.0, t_end, others)
    # the rejoin window: from the rejoin's start until the failure drill, UAV 4 converging on its slot
    rj_lo = rejoin["t_s"] if rejoin else args.cut_at + args.cut_for
    hold_rejoin = _errors_in(arrays, rj_lo, args.fail_at, others)
    worst_t, worst_uav = _worst_in(arrays, rj_lo, args.fail_at, others)
    early_isolation = [e for e in events if e["kind"] == "isolate" and e["t_s"] < args.fail_at]
    latency = drill_loss["latency_s"] if drill_loss else None
    checks: dict[str, dict[str, Any]] = {
        "link_loss_detected": {"ok": drill_loss is not None and drill_loss["detected_at_s"] is not None,
                               "detail": drill_loss},
        "topology_within_0.5_s": {"ok": latency is not None and latency <= 0.5, "latency_s": latency},
        "others_hold_during_cut": {"ok": hold_cut < HOLD_M, "max_error_m": hold_cut, "bound_m": HOLD_M},
        "uav4_loiters_by_itself": {"ok": loiter is not None, "t_s": loiter},
        "uav4_rejoins": {"ok": rejoin is not None and complete is not None,
                         "t_s": rejoin["t_s"] if rejoin else None,
                         "complete_t_s": complete["t_s"] if complete else None},
        "others_hold_during_rejoin": {"ok": hold_rejoin < HOLD_M and not early_isolation,
                                      "max_error_m": hold_rejoin, "bound_m": HOLD_M,
                                      "worst_at_s": worst_t, "worst_uav": worst_uav,
                                      "isolated_before_failure": [e["sysid"] for e in early_isolation]},
        "uav4_isolated_after_failure": {"ok": isolate is not None,
                                        "t_s": isolate["t_s"] if isolate else None,
                                        "ace": isolate["ace"] if isolate else None},
        "others_recover": {"ok": recovered < HOLD_M, "max_error_m_last_5_s": recovered, "bound_m": HOLD_M},
    }
    for c in checks.values():  # JSON has no NaN
        for k, v in list(c.items()):
            if isinstance(v, float) and not math.isfinite(v):
                c[k] = None
    sec = service.cfg.security
    return {
        "formation_id": service.cfg.formation_id, "sysids": sysids, "drill_sysid": DRILL_SYSID,
        "uav_of_sysid": {str(s): i for i, s in enumerate(sysids)},
        "timeline_s": {"cut_at": args.cut_at, "cut_for": args.cut_for, "fail_at": args.fail_at,
                       "duration": args.duration},
        "wall_time_s": wall_s, "ticks": service.stats.ticks, "late_ticks": service.stats.late,
        **{k: v for k, v in service.stats.percentiles_ms().items()},
        "ace_threshold": sec.ace_threshold, "ace_window_s": sec.ace_window_s,
        "ace_timeline_columns": ["t_s", "ace_all_m2s", "ace_graph_m2s"],
        "ace_timeline": [list(row) for row in (bridge.ace_timeline if bridge else [])],
        "link_loss": losses, "modes": [[t, s, m] for t, s, m in modes], "commands": replies,
        "events": events, "checks": checks,
    }, arrays


def _summary(report: dict[str, Any], out: Path) -> None:
    print("\n== gcs demo: summary ==")
    for ll in report["link_loss"]:
        lat = ll["latency_s"]
        print(f"link loss UAV {ll['uav']} (sysid {ll['sysid']}): last frame {ll['cut_at_s']:.2f} s, "
              f"detected {ll['detected_at_s']:.2f} s, topology "
              + (f"{ll['topology_at_s']:.2f} s, latency {lat:.3f} s" if lat is not None else "not changed"))
    for name, c in report["checks"].items():
        rest = ", ".join(f"{k}={_fmt(v)}" for k, v in c.items() if k not in ("ok", "detail"))
        print(f"  [{'ok' if c['ok'] else 'FAILED'}] {name}" + (f" ({rest})" if rest else ""))
    print(f"{len(report['events'])} events; report {out / 'report.json'}, plots {out}/*.png, "
          f"event log {out / 'events.jsonl'}")


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)
