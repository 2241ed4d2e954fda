"""docker/: the compose file parses and every service runs a command the package provides.

No Docker engine runs on the project's machines, so nothing here builds or starts a container. What is
checked: each service's command names a console script of pyproject's [project.scripts] and parses
with that script's own argparse parser (a renamed or removed option fails here); the services are
wired to each other (the fleet streams to where `gcs serve` listens, `gcs serve` joins the router's
endpoint); everything stays on loopback in one shared network namespace; the Dockerfile copies what
exists and installs the package.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import re
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
DOCKER = REPO / "docker"
IPV4 = re.compile(r"\b\d{1,3}(?:\.\d{1,3}){3}\b")


def _compose() -> dict[str, Any]:
    data = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert isinstance(data, dict) and isinstance(data.get("services"), dict), data
    return data


def _scripts() -> dict[str, str]:
    scripts: dict[str, str] = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    return scripts


def _parse(command: list[str]) -> argparse.Namespace:
    """Parse ``command`` with the parser of the console script it names (usage errors fail the test)."""
    script, *args = command
    scripts = _scripts()
    assert script in scripts, f"{script!r} is not a console script of the package: {sorted(scripts)}"
    module = importlib.import_module(scripts[script].split(":")[0])
    parser: argparse.ArgumentParser = module.build_parser()
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return parser.parse_args(args)
    except SystemExit as exc:
        raise AssertionError(f"{command}: rejected by {script}'s parser (exit {exc.code}): "
                             f"{err.getvalue().strip()}") from None


def test_compose_has_the_three_services_from_one_image() -> None:
    services = _compose()["services"]
    assert set(services) == {"router", "fleet", "gcs"}
    images = {name: svc.get("image") for name, svc in services.items()}
    assert len(set(images.values())) == 1 and None not in images.values(), images
    for name, svc in services.items():
        assert svc["build"] == {"context": "..", "dockerfile": "docker/Dockerfile"}, name
        cmd = svc["command"]
        assert isinstance(cmd, list) and all(isinstance(a, str) for a in cmd), (name, cmd)


@pytest.mark.parametrize("service", ["router", "fleet", "gcs"])
def test_every_command_parses_with_the_package_cli(service: str) -> None:
    cmd = _compose()["services"][service]["command"]
    args = _parse(cmd)
    if cmd[0] == "gcs":  # a subcommand was chosen, with its handler
        assert args.command == cmd[1] and callable(args.func), args


def test_services_are_wired_to_each_other() -> None:
    services = _compose()["services"]
    router = _parse(services["router"]["command"])
    fleet = _parse(services["fleet"]["command"])
    gcs = _parse(services["gcs"]["command"])
    assert (router.command, gcs.command) == ("router", "serve")
    assert fleet.count == 5
    # the fleet streams to where gcs serve listens (its --listen, else the service config's default)
    from gcs.service.config import load_serve_config

    listen = gcs.listen or load_serve_config(None).link.listen
    assert fleet.out == [listen], (fleet.out, listen)
    # gcs serve joins the router's endpoint, and forwards nowhere
    assert router.listen and gcs.zenoh_connect == router.listen, (gcs.zenoh_connect, router.listen)
    assert gcs.no_forward
    # the router and gcs serve hold the same credentials (one volume), neither runs without them
    assert router.credentials and gcs.credentials == router.credentials and not router.no_auth
    mounts = {name: [v.split(":", 1) for v in services[name].get("volumes", [])]
              for name in ("router", "gcs")}
    for name in ("router", "gcs"):
        assert [router.credentials] == [dst for src, dst in mounts[name] if src == "credentials"], mounts


def test_loopback_only_in_one_network_namespace() -> None:
    services = _compose()["services"]
    for name in ("fleet", "gcs"):
        assert services[name].get("network_mode") == "service:router", name  # the router's 127.0.0.1
        assert "router" in services[name]["depends_on"], name
    for name, svc in services.items():
        assert "ports" not in svc and "networks" not in svc, name  # nothing published off loopback
        addresses = {a for arg in svc["command"] for a in IPV4.findall(arg)}
        assert addresses <= {"127.0.0.1"}, (name, addresses)
        assert "--allow-remote" not in svc["command"], name


def test_dockerfile_copies_what_exists_and_installs_both_scripts() -> None:
    lines = [ln.strip() for ln in (DOCKER / "Dockerfile").read_text().splitlines()
             if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines[0].startswith("FROM python:3.11")
    copies = [ln.split()[1:-1] for ln in lines if ln.startswith("COPY ")]
    sources = {src for c in copies for src in c}
    for src in sources:
        assert (REPO / src).exists(), src
    packages = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    wanted = {p.rstrip("*") for p in packages["include"]}
    assert wanted <= sources and {"pyproject.toml", "README.md"} <= sources, sources
    run = " ".join(ln for ln in lines if ln.startswith("RUN "))
    assert "pip install ." in run
    for script in _scripts():
        assert f"{script} --help" in run, script  # the image build fails if a script does not start
