"""``gcs serve`` configuration: the example loads, bad values name their field."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.service.config import ServeConfigError, build_serve_config, load_serve_config

REPO = Path(__file__).resolve().parent.parent


def test_the_example_file_holds_the_defaults() -> None:
    example = load_serve_config(REPO / "gcs" / "serve_example.toml")
    assert example == build_serve_config({})
    assert example.fleet.sysids == [1, 2, 3, 4, 5]
    assert example.control.offsets_ne_m(4) == [(10.0, 10.0), (20.0, 20.0), (30.0, 30.0), (40.0, 40.0)]


@pytest.mark.parametrize(("raw", "field", "words"), [
    ({"link": {"listen": "203.0.113.5:14550"}}, "link", "not loopback"),
    ({"link": {"forward": "198.51.100.1:14551"}}, "link", "not loopback"),
    ({"link": {"listen": "127.0.0.1:99999"}}, "link", "outside"),
    ({"link": {"link_timeout_s": 0}}, "link.link_timeout_s", "greater than 0"),
    ({"link": {"lisen": "127.0.0.1:1"}}, "link.lisen", "Extra inputs"),
    ({"fleet": {"leader": 2}}, "fleet", "also listed"),
    ({"fleet": {"followers": [2, 2]}}, "fleet.followers", "distinct"),
    ({"control": {"lambda_interval": [5.0, 1.0]}}, "control.lambda_interval", "0 < lo < hi"),
    ({"control": {"h": [[10.0, 10.0]]}}, "control.h", "1 offsets for 4 followers"),
    ({"bus": {"connect": ["tcp/198.51.100.7:7447"]}}, "bus.connect", "not a loopback address"),
    ({"bus": {"listen": ["bogus"]}}, "bus.listen", "expected PROTOCOL/HOST:PORT"),
    ({"bus": {"state_hz": 0}}, "bus.state_hz", "greater than 0"),
    ({"control": {"topology": "ring"}}, "control.topology", "full"),
    ({"formation_id": "a/b"}, "formation_id", "pattern"),
])
def test_bad_values_name_the_field(raw: dict, field: str, words: str) -> None:
    with pytest.raises(ServeConfigError) as ei:
        build_serve_config(raw, source="x.toml")
    msg = str(ei.value)
    assert msg.startswith(f"x.toml: {field}") and words in msg, msg


def test_remote_addresses_need_allow_remote() -> None:
    cfg = build_serve_config({"link": {"allow_remote": True, "listen": "0.0.0.0:14550"}})
    assert cfg.link.listen == "0.0.0.0:14550"


def test_overrides_apply_over_the_file_and_none_keeps_the_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[fleet]\nreacquire = true\n[control]\nrate_hz = 25.0\n')
    over = {"control": {"rate_hz": None, "topology": "line"}, "fleet": {"reacquire": None}}
    cfg = load_serve_config(f, over)
    assert cfg.control.rate_hz == 25.0 and cfg.control.topology == "line" and cfg.fleet.reacquire


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ServeConfigError, match="cannot read"):
        load_serve_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[link\n")
    with pytest.raises(ServeConfigError, match="not valid TOML"):
        load_serve_config(bad)
