"""``gcs compare SCENARIO.toml``: the same scenario flown live on a loopback fleet and run offline.

Live: a ``vehicle-sim`` fleet (a subprocess, on ephemeral ports) starts in the scenario's initial
condition -- the leader at the origin heading east, so the circle the service puts through it is the
paper's (centre 200 m south, ``v(0) = [R, 0]``), the followers at ``h_i`` plus the scenario's initial
error -- flying straight in MANUAL; the service (in this process, listening on an ephemeral port)
re-acquires them in GUIDED and flies the scenario: its graph events between ticks, its faults through
the vehicles' ``SIM_*`` parameters at their times. Offline: :mod:`gcs.offline.simulator` on the same
file. Both ACEs use the scenario's window and ``integral`` L2 norm.

Output (``--json``): ``{"scenario", "sitl_ace", "offline_ace", "ratio", "entries": {"sitl": {..},
"offline": {..}}, "window_s", "live": {the service's tick figures}, "fleet": {the simulator's physics steps,
late and skipped}, "valid": false when the simulator skipped physics steps (then the numbers measure the
machine's load, not the loop), "invalid_reason"}``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from gcs.links.fleet_link import FleetLinkError
from gcs.offline.simulator import simulate
from gcs.scenario.config import SCENARIO_DIR, Method, ScenarioConfig, ScenarioFileError, load_scenario
from gcs.scenario.plan import ScenarioPlan
from gcs.scenario.runs import formation_vectors, prepare_run
from gcs.service.config import build_serve_config
from gcs.service.harness import fly_with_fleet
from gcs.service.runner import LiveService, ServiceError

__all__ = ["fleet_file_for", "fleet_stats", "resolve_scenario", "run_compare"]

EXIT_RUNTIME = 1
EXIT_USAGE = 2


def fleet_file_for(cfg: ScenarioConfig, gcs_port: int) -> str:
    """A vehicle-sim fleet file (TOML) that starts the fleet in the scenario's initial condition."""
    h = formation_vectors(cfg)
    e0 = cfg.formation.initial_error
    offsets = ", ".join(f"[{float(row[0] + e0[0])!r}, {float(row[1] + e0[1])!r}]" for row in h)
    return (
        f"count = {h.shape[0] + 1}\nbase_port = 0\nouts = [\"127.0.0.1:{gcs_port}\"]\n"
        f"fleet_id = \"compare-{cfg.name}\"\n\n"
        "[formation]\n# the leader at the origin heading east; followers at h_i + the initial error\n"
        f"heading_deg = 90.0\nmode = \"MANUAL\"\noffsets_ne_m = [{offsets}]\n"
    )


def _offline(cfg: ScenarioConfig) -> dict[str, Any]:
    method = Method.FRFTC if Method.FRFTC in cfg.methods else cfg.methods[0]
    return simulate([prepare_run(cfg, method)]).row(0)


async def _live(cfg: ScenarioConfig, workdir: Path, say: Any) -> dict[str, Any]:
    n = cfg.formation.n_followers
    h = formation_vectors(cfg)
    serve = build_serve_config({
        "formation_id": "compare",
        "link": {"listen": "127.0.0.1:0", "forward": None, "tlog_dir": str(workdir)},
        "fleet": {"leader": 1, "followers": list(range(2, n + 2)), "reacquire": True,
                  "startup_timeout_s": 30.0},
        "control": {"omega_rad_s": cfg.control.omega_rad_s, "radius_m": cfg.control.radius_m,
                    "lambda_interval": list(cfg.control.lambda_interval),
                    "h": [[float(r[0]), float(r[1])] for r in h], "do_gain": cfg.control.do_gain},
        "status": {"interval_s": 10.0},
        "bus": {"enabled": False},
        "security": {"event_log": None},
    })
    plan = ScenarioPlan.build(cfg, serve.fleet.sysids)
    service = LiveService(serve, scenario=plan, tlog_path=workdir / "compare.tlog", say=say)
    fleet_file = workdir / "fleet.toml"

    def fleet_args(port: int) -> list[str]:
        fleet_file.write_text(fleet_file_for(cfg, port))
        return ["--config", str(fleet_file)]

    await fly_with_fleet(service, fleet_args, workdir)
    result = service.result()
    if "ace" not in result:
        raise ServiceError("the live run recorded no ticks")
    result["fleet"] = fleet_stats(workdir / "fleet.stdout")
    return result


_STATS = re.compile(r"steps=(\d+) late=(\d+) skipped=(\d+) max_lag=([\d.]+)ms")


def fleet_stats(stdout: Path) -> dict[str, float]:
    """The fleet's physics figures from its final ``stats:`` line: steps, late and skipped steps, the
    largest lag (ms). A skipped step is time the vehicles did not fly (a CPU-starved simulator), which
    shows in the live ACE as a jump of the whole fleet behind its reference."""
    try:
        text = stdout.read_text(errors="replace")
    except OSError:
        return {}
    found = list(_STATS.finditer(text))
    if not found:
        return {}
    m = found[-1]
    return {"steps": int(m.group(1)), "late_steps": int(m.group(2)), "skipped_steps": int(m.group(3)),
            "max_lag_ms": float(m.group(4))}




def resolve_scenario(text: str) -> Path:
    """A scenario path, or a shipped scenario's name (``live_transient``: gcs/scenarios/<name>.toml)."""
    p = Path(text)
    if not p.exists() and p.suffix == "" and p.parent == Path("."):
        shipped = SCENARIO_DIR / f"{text}.toml"
        if shipped.exists():
            return shipped
    return p


def run_compare(args: argparse.Namespace) -> int:
    try:
        cfg = load_scenario(resolve_scenario(args.scenario))
    except ScenarioFileError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    say = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.quiet else (lambda line: None)
    try:
        offline = _offline(cfg)
    except (ValueError, RuntimeError) as exc:
        print(f"gcs: error: offline run of {args.scenario}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        with tempfile.TemporaryDirectory(prefix="gcs-compare-") as tmp:
            workdir = Path(args.keep) if args.keep else Path(tmp)
            workdir.mkdir(parents=True, exist_ok=True)
            live = asyncio.run(_live(cfg, workdir, say))
    except (ServiceError, FleetLinkError) as exc:
        print(f"gcs: error: live run: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    sitl = live.pop("ace")
    out = {
        "scenario": cfg.name,
        "sitl_ace": sitl["ace"],
        "offline_ace": offline["ace"],
        "ratio": sitl["ace"] / offline["ace"] if offline["ace"] else None,
        "window_s": list(cfg.sim.window_s),
        "entries": {"sitl": sitl["entries"], "offline": offline["entries"]},
        "live": {k: v for k, v in live.items() if k not in ("link", "fleet")},
        "fleet": live.get("fleet", {}),
    }
    out["valid"], out["invalid_reason"] = _validity(out["fleet"])
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{cfg.name}: SITL ACE {out['sitl_ace']:.3f}, offline ACE {out['offline_ace']:.3f} "
              f"(ratio {out['ratio']:.3f}) over {cfg.sim.window_s[0]:g}-{cfg.sim.window_s[1]:g} s"
              + ("" if out["valid"] else f"; NOT COMPARABLE: {out['invalid_reason']}"))
    return 0


def _validity(fleet: dict[str, Any]) -> tuple[bool, str | None]:
    """A run is comparable when the simulator flew all the time: a skipped physics step (the fleet
    process starved of CPU for more than 0.25 s) freezes every aircraft while its reference moves on, so
    the leader ends up ``31 m/s x stall`` behind and that error, not the control loop, fills the ACE."""
    if not fleet:
        return False, "the fleet's stats line was not found"
    if fleet.get("skipped_steps", 0) > 0:
        return False, (f"the simulator skipped {fleet['skipped_steps']} physics steps (largest lag "
                       f"{fleet.get('max_lag_ms', 0.0):.0f} ms): a CPU-starved machine; run it again on a "
                       "quiet one")
    return True, None
