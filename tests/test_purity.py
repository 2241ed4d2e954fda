"""Rules of the house, checked by folder: what a module may import follows from where it lives.

* pure cores -- everything under gcs/control (with gcs/control/design), gcs/security and
  vehicle_sim/model, plus protocol/{faults,sim_params,ardupilot}.py -- import numpy/scipy/cvxpy and
  other pure modules at most: never pymavlink, asyncio, sockets, zenoh or the link layer protocol.link
  (the offline simulator and the live service call the same pure functions);
* vehicle_sim/endpoint (the vehicle's MAVLink behaviour) has no asyncio and no socket, and does not
  reach up into the vehicle_sim shell (fleet, control_port, cli, config);
* gcs/service and gcs/scenario import nothing from gcs.offline (a scenario's home is gcs/scenario);
* no import cycle between packages, and no import circle inside the cores;
* in protocol/link only the UDP shell (udp.py) imports asyncio.

Checked statically (every import statement, function-local and TYPE_CHECKING ones included) and, for
the I/O rules, at run time (a fresh interpreter importing the modules).
"""

import ast
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = ("gcs", "protocol", "vehicle_sim")
PURE_FOLDERS = ("gcs/control", "gcs/security", "vehicle_sim/model")
PURE_SINGLE_FILES = ("protocol/faults.py", "protocol/sim_params.py", "protocol/ardupilot.py")
PURE_FILES = sorted(
    [*(p for d in PURE_FOLDERS for p in (ROOT / d).rglob("*.py")), *(ROOT / f for f in PURE_SINGLE_FILES)]
)
ENDPOINT_FILES = sorted((ROOT / "vehicle_sim" / "endpoint").rglob("*.py"))
ALLOWED_THIRD_PARTY = {"numpy", "scipy", "cvxpy"}
FORBIDDEN = {"asyncio", "socket", "selectors", "ssl", "zenoh", "pymavlink", "subprocess", "threading.Timer"}
#: What the endpoint must not import: I/O (it is handed datagrams and a clock) and the shell above it.
ENDPOINT_IO = {"asyncio", "socket", "selectors", "ssl", "zenoh", "subprocess"}
ENDPOINT_MAY_IMPORT = ("protocol", "vehicle_sim.model", "vehicle_sim.endpoint")
ENDPOINT_MAY_NOT_IMPORT = ("protocol.link.udp",)
#: First-party modules no pure core may import, whatever else allows them.
FORBIDDEN_FIRST_PARTY = {"protocol.link"}
NO_OFFLINE_FOLDERS = ("gcs/service", "gcs/scenario")
#: gcs/'s root holds modules of several kinds side by side (CLI modules, apps, plots, the event
#: log) until the gcs/cli split; each counts as a node of its own in the package graph.
ROOTS_SPLIT_BY_MODULE = {"gcs"}
LINK_FILES = sorted((ROOT / "protocol" / "link").glob("*.py"))
#: The only module of protocol/link that may import asyncio (or any other I/O library).
LINK_IO_SHELL = ROOT / "protocol" / "link" / "udp.py"
STDLIB_OK = set(sys.stdlib_module_names) - FORBIDDEN
ALL_FILES = sorted(p for top in FIRST_PARTY for p in (ROOT / top).rglob("*.py"))


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _package_of(path: Path) -> str:
    """The package a module belongs to (a package's __init__ is the package itself)."""
    name = _module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _resolve(name: str) -> str | None:
    """The first-party module (or package) a dotted import name lands in; None if there is none
    (``from gcs.control.model import Plant`` -> ``gcs.control.model``)."""
    parts = name.split(".")
    while parts:
        base = ROOT.joinpath(*parts)
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            return ".".join(parts)
        parts.pop()
    return None


def _imports(path: Path) -> list[str]:
    """Every dotted name the module imports (relative imports made absolute); ``from a import b``
    gives both ``a`` and ``a.b`` (b may be a module)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(path).split(".")[: len(_package_of(path).split(".")) - (node.level - 1)]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            out.append(mod)
            if mod.split(".")[0] in FIRST_PARTY:
                out += [f"{mod}.{a.name}" for a in node.names]
    return out


def _first_party(path: Path) -> set[str]:
    """The first-party modules ``path`` imports (resolved), itself left out."""
    got = {_resolve(n) for n in _imports(path) if n.split(".")[0] in FIRST_PARTY}
    return {m for m in got if m is not None} - {_module_name(path)}


def _in(name: str, prefixes: Iterable[str]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


PURE_MODULES = {_module_name(p) for p in PURE_FILES}


def test_the_rule_folders_exist_and_hold_modules() -> None:
    # a renamed folder would leave the checks below with nothing to check
    for d in (*PURE_FOLDERS, "vehicle_sim/endpoint", *NO_OFFLINE_FOLDERS):
        assert len([p for p in (ROOT / d).rglob("*.py") if p.name != "__init__.py"]) >= 2, d
    assert all((ROOT / f).is_file() for f in PURE_SINGLE_FILES)


@pytest.mark.parametrize("path", PURE_FILES, ids=_rel)
def test_pure_module_imports_only_math(path: Path) -> None:
    for name in _imports(path):
        top = name.split(".")[0]
        if top in ALLOWED_THIRD_PARTY or top == "__future__" or not name:
            continue
        if top in FIRST_PARTY:
            mod = _resolve(name)
            assert mod is not None, f"{_rel(path)} imports {name}, which does not exist"
            assert not _in(mod, FORBIDDEN_FIRST_PARTY), (
                f"{_rel(path)} imports {mod}: pure cores never use the MAVLink link layer"
            )
            assert mod in PURE_MODULES or mod in FIRST_PARTY, (
                f"{_rel(path)} imports {mod}, which is not part of a pure core"
            )
            continue
        assert top in STDLIB_OK, f"{_rel(path)} imports {name!r}: pure cores use numpy/scipy/cvxpy only"


def _loaded_after_import(mods: Iterable[str], watch: Iterable[str]) -> str:
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in mods)
        + f"print(','.join(sorted(m for m in {sorted(watch)!r} if m in sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_pure_cores_load_no_io_library_at_run_time() -> None:
    bad = _loaded_after_import(sorted(PURE_MODULES), ("pymavlink", "zenoh", "asyncio", "protocol.link"))
    assert bad == "", f"pure cores loaded I/O libraries: {bad}"


@pytest.mark.parametrize("path", ENDPOINT_FILES, ids=_rel)
def test_endpoint_module_has_no_asyncio_socket_or_shell(path: Path) -> None:
    for name in _imports(path):
        assert name.split(".")[0] not in ENDPOINT_IO, f"{_rel(path)} imports {name}: the endpoint has no I/O"
    for mod in _first_party(path):
        assert _in(mod, ENDPOINT_MAY_IMPORT) and not _in(mod, ENDPOINT_MAY_NOT_IMPORT), (
            f"{_rel(path)} imports {mod}: the endpoint uses protocol, vehicle_sim.model and itself only"
        )


def test_endpoint_loads_no_asyncio_or_socket_at_run_time() -> None:
    mods = sorted(_module_name(p) for p in ENDPOINT_FILES)
    bad = _loaded_after_import(mods, ("asyncio", "socket", "selectors", "zenoh", "vehicle_sim.config"))
    assert bad == "", f"vehicle_sim.endpoint loaded: {bad}"


@pytest.mark.parametrize("folder", NO_OFFLINE_FOLDERS)
def test_service_and_scenario_import_nothing_from_offline(folder: str) -> None:
    bad = sorted(f"{_rel(p)} -> {m}" for p in (ROOT / folder).rglob("*.py") for m in _first_party(p)
                 if _in(m, ("gcs.offline",)))
    assert bad == [], f"{folder} imports gcs.offline: {bad}"


def _node(path: Path) -> str:
    """A module's node in the package graph: its package, or itself at a root split by module."""
    pkg = _package_of(path)
    return _module_name(path) if pkg in ROOTS_SPLIT_BY_MODULE and path.name != "__init__.py" else pkg


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _module_graph(files: Iterable[Path]) -> dict[str, set[str]]:
    return {_module_name(p): _first_party(p) for p in files}


def test_no_import_cycle_between_packages() -> None:
    node_of = {_module_name(p): _node(p) for p in ALL_FILES}
    graph: dict[str, set[str]] = {}
    edges: dict[tuple[str, str], str] = {}
    for p in ALL_FILES:
        a = _node(p)
        for mod in _first_party(p):
            b = node_of.get(mod, mod)
            if a != b:
                graph.setdefault(a, set()).add(b)
                edges.setdefault((a, b), f"{_module_name(p)} -> {mod}")
    cycles = _cycles(graph)
    why = [[e for (a, b), e in sorted(edges.items()) if a in c and b in c] for c in cycles]
    assert cycles == [], f"import cycles between packages: {cycles}; through {why}"


def test_no_import_circle_inside_the_cores() -> None:
    # module by module, in the folders whose layering this project relies on
    files = [*PURE_FILES, *ENDPOINT_FILES, *(ROOT / "gcs" / "scenario").rglob("*.py")]
    graph = _module_graph(files)
    circles = _cycles(graph)
    assert circles == [], f"modules importing each other in a circle: {circles}"


def test_link_layer_exists_and_only_its_udp_shell_imports_io() -> None:
    assert LINK_IO_SHELL in LINK_FILES and len(LINK_FILES) > 2
    io_users = {p for p in LINK_FILES for name in _imports(p)
                if name.split(".")[0] in ("asyncio", "socket", "selectors", "zenoh")}
    assert io_users == {LINK_IO_SHELL}, f"I/O imports outside protocol/link/udp.py: {sorted(io_users)}"


def test_link_layer_pure_parts_load_no_asyncio_at_run_time() -> None:
    mods = [_module_name(p) for p in LINK_FILES if p != LINK_IO_SHELL and p.name != "__init__.py"]
    code = (
        "import sys\n"
        + "import protocol.link\n"
        + "".join(f"import {m}\n" for m in mods)
        + "from protocol.link import DatagramParser, Encoder, PeerTable, SigningPolicy, TlogWriter\n"
        + "print(','.join(m for m in ('asyncio', 'socket') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"protocol.link's pure modules loaded: {out.stdout.strip()}"
