"""protocol.keys: the key layout, the formation-id rule, parse() as the inverse of the builders."""

from __future__ import annotations

import pytest

from protocol import keys


def test_keys_of_a_formation() -> None:
    f = "demo"
    assert keys.formation(f) == "formation/demo"
    assert keys.state(f, 4) == "formation/demo/state/4"
    assert keys.state_all(f) == "formation/demo/state/*"
    assert keys.ace(f) == "formation/demo/ace"
    assert keys.topology(f) == "formation/demo/topology"
    assert keys.link(f, 254) == "formation/demo/link/254"
    assert keys.link_all(f) == "formation/demo/link/*"
    assert keys.event(f) == "formation/demo/event"
    assert keys.config(f) == "formation/demo/config"
    assert keys.cmd(f, "isolate") == "formation/demo/cmd/isolate"
    assert keys.cmd_all(f) == "formation/demo/cmd/**"
    assert keys.everything(f) == "formation/demo/**"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "a$b", "a#", "a?", "a b", "tab\t", "x" * 65])
def test_bad_formation_ids_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="formation id"):
        keys.state(bad, 1)


@pytest.mark.parametrize("sysid", [0, 255, -1, True, 4.0, "4"])
def test_bad_sysids_are_refused(sysid: object) -> None:
    with pytest.raises(ValueError, match="sysid"):
        keys.state("demo", sysid)  # type: ignore[arg-type]


def test_unknown_verb_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown command verb 'fly'"):
        keys.cmd("demo", "fly")


def test_parse_inverts_every_builder() -> None:
    f = "demo-1_x.y"
    assert keys.parse(keys.state(f, 7)) == keys.ParsedKey(f, "state", sysid=7)
    assert keys.parse(keys.link(f, 1)) == keys.ParsedKey(f, "link", sysid=1)
    for kind, build in (("ace", keys.ace), ("topology", keys.topology), ("event", keys.event),
                        ("config", keys.config)):
        assert keys.parse(build(f)) == keys.ParsedKey(f, kind)
    for verb in keys.COMMAND_VERBS:
        assert keys.parse(keys.cmd(f, verb)) == keys.ParsedKey(f, "cmd", verb=verb)


@pytest.mark.parametrize("key", ["formation/demo", "formation/demo/state", "formation/demo/state/x",
                                 "formation/demo/state/1/2", "other/demo/ace", "formation/demo/cmd/**",
                                 "formation/demo/ace/extra", "formation/demo/state/300"])
def test_parse_refuses_foreign_keys(key: str) -> None:
    with pytest.raises(ValueError):
        keys.parse(key)


def test_default_formation_id_is_valid() -> None:
    assert keys.validate_formation_id(keys.DEFAULT_FORMATION_ID) == keys.DEFAULT_FORMATION_ID


def test_keys_module_imports_only_the_standard_library() -> None:
    import ast
    import sys
    from pathlib import Path

    tree = ast.parse(Path(keys.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    stdlib = {*sys.stdlib_module_names, "__future__"}
    assert names and all(n.split(".")[0] in stdlib for n in names), names
