"""Rules of the house: the pure cores import numpy/scipy/cvxpy at most, never I/O libraries.

The offline simulator and the live service call the same pure functions; an I/O import sneaking into
them (pymavlink, asyncio, sockets, zenoh, the MAVLink link layer protocol.link) would break that.
Checked two ways: statically (every import statement of every pure module) and at run time (a fresh
interpreter importing all of them). In protocol/link only the UDP shell (udp.py) imports asyncio.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE_FILES = sorted(
    [
        *ROOT.glob("gcs/control/**/*.py"),
        *ROOT.glob("gcs/security/*.py"),
        ROOT / "protocol" / "faults.py",
        ROOT / "protocol" / "sim_params.py",
        ROOT / "protocol" / "ardupilot.py",
        *ROOT.glob("vehicle_sim/model/*.py"),
    ]
)
ALLOWED_THIRD_PARTY = {"numpy", "scipy", "cvxpy"}
ALLOWED_FIRST_PARTY = {
    "gcs.control",
    "gcs.security",
    "protocol.faults",
    "protocol.sim_params",
    "protocol.ardupilot",
    "vehicle_sim.model",
}
FORBIDDEN = {"asyncio", "socket", "selectors", "ssl", "zenoh", "pymavlink", "subprocess", "threading.Timer"}
#: First-party packages no pure core may import, whatever ALLOWED_FIRST_PARTY says.
FORBIDDEN_FIRST_PARTY = {"protocol.link"}
LINK_FILES = sorted((ROOT / "protocol" / "link").glob("*.py"))
#: The only module of protocol/link that may import asyncio (or any other I/O library).
LINK_IO_SHELL = ROOT / "protocol" / "link" / "udp.py"
STDLIB_OK = set(sys.stdlib_module_names) - FORBIDDEN


def _module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module in ("gcs", "protocol", "vehicle_sim"):  # `from protocol import mavlink`
                out += [f"{node.module}.{a.name}" for a in node.names]
            else:
                out.append(node.module)
    return out


@pytest.mark.parametrize("path", PURE_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_module_imports_only_math(path: Path) -> None:
    for name in _imports(path):
        top = name.split(".")[0]
        if top in ALLOWED_THIRD_PARTY or top == "__future__":
            continue
        if top in ("gcs", "protocol", "vehicle_sim"):
            assert not any(name == p or name.startswith(p + ".") for p in FORBIDDEN_FIRST_PARTY), (
                f"{path.name} imports {name}: pure cores never use the MAVLink link layer"
            )
            assert any(name == p or name.startswith(p + ".") for p in ALLOWED_FIRST_PARTY), (
                f"{path.name} imports {name}, which is not part of a pure core"
            )
            continue
        assert top in STDLIB_OK, f"{path.name} imports {name!r}: pure cores use numpy/scipy/cvxpy only"


def test_pure_cores_load_no_io_library_at_run_time() -> None:
    mods = [_module_name(p) for p in PURE_FILES if p.name != "__init__.py"]
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in mods)
        + "bad = sorted(m for m in ('pymavlink', 'zenoh', 'asyncio', 'protocol.link') if m in sys.modules)\n"
        + "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"pure cores loaded I/O libraries: {out.stdout.strip()}"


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
