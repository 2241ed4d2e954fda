"""protocol.messages / protocol.commands: the JSON contracts of every Zenoh payload.

EXAMPLES are the JSON documented in the README ("Zenoh keys and payloads"): each must decode to its
model and encode back to the same JSON. Bad payloads of every class are refused with one line that
names the field; nothing but a CommandError ever comes out of decode_command.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from protocol import commands, keys
from protocol import messages as m

ROOT = Path(__file__).resolve().parents[1]

# The README's examples, verbatim.
EXAMPLES: dict[str, str] = {
    "state": """{"schema": "frftc.state/1", "formation_id": "frftc", "sysid": 4, "role": "follower",
 "t_s": 42.5, "unix_time_s": 1767225642.5, "mode": "GUIDED", "armed": true, "status": "ACTIVE",
 "link_up": true, "link_age_s": 0.04, "pos_ned_m": [181.2, -40.3, -100.0],
 "vel_ned_mps": [9.8, 27.9, 0.0], "slot_ned_m": [181.0, -40.0], "error_m": [0.2, -0.3]}""",
    "ace": """{"schema": "frftc.ace/1", "t_s": 42.0, "window_s": 10.0, "ace": 1.25, "threshold": 50.0,
 "entries": {"1": [0.0, 0.0], "2": [0.8, 1.1], "3": [1.4, 0.9], "4": [2.6, 3.1], "5": [1.0, 1.6]}}""",
    "topology": """{"schema": "frftc.topology/1", "t_s": 42.0, "epoch": 3, "name": "line", "n_followers": 4,
 "follower_sysids": [2, 3, 4, 5], "edges": [[2, 3], [3, 4], [4, 5]], "pinned": [2], "isolated": [],
 "lost": [], "eigenvalues": [0.1206, 1.0, 2.3473, 3.5321], "certified_interval": [0.1, 5.5],
 "covered": true, "gamma": 0.71}""",
    "link": """{"schema": "frftc.link/1", "sysid": 4, "up": true, "age_s": 0.04, "rate_hz": 52.0,
 "loss_fraction": 0.0, "address": "127.0.0.1:14554"}""",
    "event": """{"schema": "frftc.event/1", "t_s": 30.2, "unix_time_s": 1767225630.2, "kind": "link_lost",
 "reason": "no valid message from 4 for 1.5 s (link_timeout 1.5 s)", "sysid": 4, "epoch": 2,
 "before": {"name": "line", "edges": [[2, 3], [3, 4], [4, 5]], "pinned": [2], "isolated": [], "lost": []},
 "after": {"name": "line", "edges": [[2, 3], [3, 5]], "pinned": [2], "isolated": [], "lost": [4]},
 "eigenvalues": [0.1981, 1.555, 3.247], "covered": true, "interval": [0.1, 5.5], "ace": 3.2,
 "actions": [{"type": "reset", "sysid": 5}], "detail": {}}""",
    "config": """{"schema": "frftc.config/1", "config": {"formation_id": "frftc", "rate_hz": 50.0,
 "vehicles": [1, 2, 3, 4, 5], "ace_threshold": 50.0}}""",
    "cmd_preset": """{"schema": "frftc.cmd/1", "cmd": "set_topology", "preset": "full"}""",
    "cmd_graph": """{"schema": "frftc.cmd/1", "cmd": "set_topology",
 "edges": [[2, 3], [3, 4], [4, 5], [5, 2]], "pinned": [2, 4], "name": "ring"}""",
    "cmd_isolate": """{"schema": "frftc.cmd/1", "cmd": "isolate", "sysid": 4}""",
    "cmd_rejoin": """{"schema": "frftc.cmd/1", "cmd": "rejoin", "sysid": 4}""",
    "drill_link_loss": """{"schema": "frftc.cmd/1", "cmd": "drill",
 "drill": {"kind": "link_loss", "sysid": 4, "at_s": 10.0, "duration_s": 15.0}}""",
    "drill_sincos": """{"schema": "frftc.cmd/1", "cmd": "drill",
 "drill": {"kind": "fault", "sysid": 1, "type": "sincos", "mu_p": 0.9, "mu_b": 0.9, "period_s": 20.0,
 "at_s": 0.0}}""",
    "drill_failure": """{"schema": "frftc.cmd/1", "cmd": "drill",
 "drill": {"kind": "fault", "sysid": 4, "type": "failure", "at_s": 5.0, "duration_s": 30.0}}""",
    "drill_clear": """{"schema": "frftc.cmd/1", "cmd": "drill", "drill": {"kind": "clear", "sysid": 4}}""",
    "reply_ok": """{"schema": "frftc.reply/1", "ok": true, "cmd": "isolate", "error": null,
 "detail": {"epoch": 4}}""",
    "reply_error": """{"schema": "frftc.reply/1", "ok": false, "cmd": "isolate",
 "error": "sysid: 9 is not a vehicle of formation frftc (vehicles 1..5)", "detail": {}}""",
}
EXAMPLE_TYPES = {
    "state": m.StateMsg, "ace": m.AceMsg, "topology": m.TopologyMsg, "link": m.LinkMsg, "event": m.EventMsg,
    "config": m.ConfigMsg, "cmd_preset": m.SetTopologyCmd, "cmd_graph": m.SetTopologyCmd,
    "cmd_isolate": m.IsolateCmd, "cmd_rejoin": m.RejoinCmd, "drill_link_loss": m.DrillCmd,
    "drill_sincos": m.DrillCmd, "drill_failure": m.DrillCmd, "drill_clear": m.DrillCmd,
    "reply_ok": m.CommandReply, "reply_error": m.CommandReply,
}


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_readme_example_decodes_and_encodes_back(name: str) -> None:
    text = EXAMPLES[name]
    msg = m.decode(text)
    assert type(msg) is EXAMPLE_TYPES[name]
    assert json.loads(msg.to_json()) == json.loads(text)
    assert type(msg).from_json(msg.to_json()) == msg


def test_every_payload_model_has_an_example() -> None:
    covered = {str(t.SCHEMA) for t in EXAMPLE_TYPES.values()}  # type: ignore[attr-defined]
    assert covered == {*m.MODELS_BY_SCHEMA, m.CMD_SCHEMA}
    assert {type(m.decode(EXAMPLES[n])).__name__ for n in EXAMPLES} >= {
        c.__name__ for c in commands.COMMAND_MODELS.values()}


def test_round_trip_of_python_built_models() -> None:
    snap = m.TopologySnapshot(name="full", edges=[(2, 3)], pinned=[2], isolated=[4])
    built: list[m.Payload] = [
        m.StateMsg(formation_id="f", sysid=1, role="leader", t_s=0.0, unix_time_s=1.0, mode="LOITER",
                   armed=False, status="lost",  # type: ignore[arg-type]  # lower case on purpose
                   link_up=False, link_age_s=None, pos_ned_m=(0, 0, 0),
                   vel_ned_mps=(0, 0, 0), slot_ned_m=(0, 0), error_m=(0, 0)),
        m.AceMsg(t_s=1, window_s=5, ace=0, threshold=0, entries={}),
        m.TopologyMsg(t_s=0, epoch=0, name="none", n_followers=0, follower_sysids=[], edges=[], pinned=[],
                      eigenvalues=[], certified_interval=(0.1, 0.1), covered=False, gamma=None),
        m.LinkMsg(sysid=254, up=False, age_s=None, rate_hz=0, loss_fraction=1.0),
        m.EventMsg(t_s=1, unix_time_s=2, kind="drill_started", reason="operator", epoch=0, detail={"a": [1]}),
        m.EventMsg(t_s=1, unix_time_s=2, kind="isolate", reason="r", sysid=3, epoch=5, before=snap,
                   after=snap, eigenvalues=[1.0], covered=True, interval=(0.1, 5.5), ace=60.0,
                   actions=[{"type": "command_mode", "sysid": 3, "mode": 12, "mode_name": "LOITER"}]),
        m.ConfigMsg(config={"nested": {"x": [1, 2.5, None, True]}}),
        m.DrillCmd(drill=m.FaultDrill(sysid=2, type="saturation", p_max_n=30.0, beta_max_rad=0.5)),
        m.DrillCmd(drill=m.FaultDrill(sysid=2, type="constant", mu_p=0.5, mu_b=0.0, at_s=1, duration_s=600)),
    ]
    for msg in built:
        assert type(msg).from_json(msg.to_json()) == msg
        assert m.decode(msg.to_json()) == msg
    # the security schema's lower-case status is accepted
    assert isinstance(built[0], m.StateMsg) and built[0].status == "LOST"


def _cmd(**fields: object) -> str:
    return json.dumps({"schema": "frftc.cmd/1", **fields})


def _drill(**fields: object) -> str:
    return _cmd(cmd="drill", drill=fields)


BAD_COMMANDS: list[tuple[str | bytes, str]] = [
    (b"\xff\xfe{", "payload: not UTF-8"),
    (b"", "payload: empty"),
    (b"{", "payload: bad JSON"),
    (b"[1, 2]", "payload: expected a JSON object, got list"),
    (b'"isolate"', "payload: expected a JSON object, got str"),
    (b'{"schema": "frftc.cmd/1", "cmd": "isolate", "sysid": NaN}', "NaN"),
    (b"[" * 50_000, "payload: bad JSON"),
    (b'{"cmd": "isolate", "sysid": 4}', "schema: missing"),
    (_cmd(cmd="isolate", sysid=4).replace("cmd/1", "cmd/2"),
     "schema: expected 'frftc.cmd/1', got 'frftc.cmd/2'"),
    (_cmd(cmd="isolate", sysid=4).replace("frftc.cmd/1", "frftc.state/1"), "schema: expected"),
    (json.dumps({"schema": "frftc.cmd/1", "sysid": 4}), "cmd: missing"),
    (_cmd(cmd="fly", sysid=4), "cmd: unknown command 'fly'"),
    (_cmd(cmd=7, sysid=4), "cmd: unknown command 7"),
    (_cmd(cmd="isolate"), "sysid: Field required"),
    (_cmd(cmd="isolate", sysid="4"), "sysid: Input should be a valid integer"),
    (_cmd(cmd="isolate", sysid=4.0), "sysid: Input should be a valid integer"),
    (_cmd(cmd="isolate", sysid=True), "sysid: Input should be a valid integer"),
    (_cmd(cmd="isolate", sysid=0), "sysid: Input should be greater than or equal to 1"),
    (_cmd(cmd="rejoin", sysid=255), "sysid: Input should be less than or equal to 254"),
    (_cmd(cmd="isolate", sysid=4, force=True), "force: Extra inputs are not permitted"),
    (_cmd(cmd="set_topology"), "give a preset"),
    (_cmd(cmd="set_topology", preset="star"), "preset: Input should be 'full' or 'line'"),
    (_cmd(cmd="set_topology", preset="full", edges=[[2, 3]], pinned=[2]), "not both"),
    (_cmd(cmd="set_topology", edges=[[2, 3]]), "both edges and pinned"),
    (_cmd(cmd="set_topology", edges=[[2, 3]], pinned=[]), "pinned: at least one"),
    (_cmd(cmd="set_topology", edges=[[2, 2]], pinned=[2]), "edges: (2, 2) joins a vehicle to itself"),
    (_cmd(cmd="set_topology", edges=[[2, 3], [3, 2]], pinned=[2]), "edges: (3, 2) is given twice"),
    (_cmd(cmd="set_topology", edges=[[2, 3, 4]], pinned=[2]), "edges.0"),
    (_cmd(cmd="set_topology", edges=[[2, 300]], pinned=[2]), "edges.0.1"),
    (_cmd(cmd="set_topology", preset="line", name="x"), "name: only for an explicit graph"),
    (_cmd(cmd="drill"), "drill: Field required"),
    (_drill(kind="flood", sysid=4), "drill: Input tag 'flood'"),
    (_drill(sysid=4, duration_s=1), "drill: Unable to extract tag"),
    (_drill(kind="link_loss", sysid=4), "drill.duration_s: Field required"),
    (_drill(kind="link_loss", sysid=4, duration_s=0), "drill.duration_s: Input should be greater than 0"),
    (_drill(kind="link_loss", sysid=4, duration_s=601),
     "drill.duration_s: Input should be less than or equal to 600"),
    (_drill(kind="link_loss", sysid=4, duration_s=5, at_s=-1),
     "drill.at_s: Input should be greater than or equal to 0"),
    (_drill(kind="link_loss", sysid=4, duration_s="5"), "drill.duration_s: Input should be a valid number"),
    (_drill(kind="link_loss", sysid=4, duration_s=5, extra=1), "drill.extra: Extra inputs are not permitted"),
    (_drill(kind="fault", sysid=4), "drill.type: Field required"),
    (_drill(kind="fault", sysid=4, type="melt"), "drill.type: Input should be"),
    (_drill(kind="fault", sysid=4, type="constant"), "mu_p is required for type 'constant'"),
    (_drill(kind="fault", sysid=4, type="constant", mu_p=1.5, mu_b=0),
     "drill.mu_p: Input should be less than or equal to 1"),
    (_drill(kind="fault", sysid=4, type="constant", mu_p=0.5, mu_b=-0.1),
     "drill.mu_b: Input should be greater"),
    (_drill(kind="fault", sysid=4, type="sincos", mu_p=0.9, mu_b=0.9),
     "period_s is required for type 'sincos'"),
    (_drill(kind="fault", sysid=4, type="sincos", mu_p=0.9, mu_b=0.9, period_s=0),
     "drill.period_s: Input should be greater than 0"),
    (_drill(kind="fault", sysid=4, type="failure", mu_p=0.9), "mu_p does not apply to type 'failure'"),
    (_drill(kind="fault", sysid=4, type="constant", mu_p=0.1, mu_b=0.1, period_s=3),
     "period_s does not apply"),
    (_drill(kind="fault", sysid=4, type="saturation", p_max_n=0), "drill.p_max_n: Input should be greater"),
    (_drill(kind="fault", sysid=4, type="failure", duration_s=0),
     "drill.duration_s: Input should be greater than 0"),
    (_drill(kind="clear"), "drill.sysid: Field required"),
    (_drill(kind="clear", sysid=4, at_s=1), "drill.at_s: Extra inputs are not permitted"),
]


@pytest.mark.parametrize(("payload", "expected"), BAD_COMMANDS,
                         ids=[f"bad{i}" for i in range(len(BAD_COMMANDS))])
def test_bad_commands_are_refused_naming_the_field(payload: str | bytes, expected: str) -> None:
    with pytest.raises(m.CommandError) as info:
        m.decode_command(payload)
    text = str(info.value)
    assert expected in text
    assert "\n" not in text and len(text) < 400


@pytest.mark.parametrize("model", [m.StateMsg, m.AceMsg, m.TopologyMsg, m.LinkMsg, m.EventMsg, m.ConfigMsg,
                                   m.CommandReply])
def test_telemetry_decoders_refuse_wrong_schema_and_unknown_fields(model: type[m.Payload]) -> None:
    name = next(n for n, t in EXAMPLE_TYPES.items() if t is model)
    obj = json.loads(EXAMPLES[name])
    with pytest.raises(m.PayloadError, match="schema: expected"):
        model.from_json(json.dumps({**obj, "schema": obj["schema"].replace("/1", "/2")}))
    with pytest.raises(m.PayloadError, match="schema: missing"):
        model.from_json(json.dumps({k: v for k, v in obj.items() if k != "schema"}))
    with pytest.raises(m.PayloadError, match="bogus: Extra inputs are not permitted"):
        model.from_json(json.dumps({**obj, "bogus": 1}))


def test_telemetry_field_errors_name_the_field() -> None:
    state = json.loads(EXAMPLES["state"])
    for field, value, expected in [
        ("sysid", 0, "sysid: Input should be greater than or equal to 1"),
        ("role", "wingman", "role: Input should be 'leader' or 'follower'"),
        ("status", "GONE", "status: Input should be 'ACTIVE', 'LOST', 'ISOLATED', 'REJOINING' or 'PARKED'"),
        ("pos_ned_m", [1, 2], "pos_ned_m.2: Field required"),
        ("formation_id", "a/b", "formation_id: formation id 'a/b' must not contain '/'"),
        ("link_age_s", -1, "link_age_s: Input should be greater than or equal to 0"),
    ]:
        with pytest.raises(m.PayloadError) as info:
            m.StateMsg.from_json(json.dumps({**state, field: value}))
        assert expected in str(info.value)
    event = json.loads(EXAMPLES["event"])
    with pytest.raises(m.PayloadError, match="kind: unknown event kind 'panic'"):
        m.EventMsg.from_json(json.dumps({**event, "kind": "panic"}))
    with pytest.raises(m.PayloadError, match=r"after\.edges"):
        m.EventMsg.from_json(json.dumps({**event, "after": {**event["after"], "edges": [[3, 3]]}}))
    topo = json.loads(EXAMPLES["topology"])
    with pytest.raises(m.PayloadError, match="follower_sysids has 3 entries, n_followers is 4"):
        m.TopologyMsg.from_json(json.dumps({**topo, "follower_sysids": [2, 3, 4]}))
    with pytest.raises(m.PayloadError, match="lo > hi"):
        m.TopologyMsg.from_json(json.dumps({**topo, "certified_interval": [5.5, 0.1]}))
    with pytest.raises(m.PayloadError, match="loss_fraction"):
        m.LinkMsg.from_json(json.dumps({**json.loads(EXAMPLES["link"]), "loss_fraction": 1.5}))
    with pytest.raises(m.PayloadError, match="error: required when ok is false"):
        m.CommandReply.from_json('{"schema": "frftc.reply/1", "ok": false}')


def test_models_are_frozen_and_refuse_non_finite_numbers() -> None:
    msg = m.LinkMsg(sysid=4, up=True, age_s=0.1, rate_hz=10, loss_fraction=0)
    with pytest.raises(ValidationError):
        msg.up = False
    with pytest.raises(ValidationError, match="finite"):
        m.AceMsg(t_s=float("nan"), window_s=1, ace=0, threshold=1)
    with pytest.raises(ValidationError, match="finite"):
        m.EventMsg(t_s=0, unix_time_s=0, kind="rejoin", reason="", epoch=0, eigenvalues=[float("inf")])


def test_decode_dispatches_on_schema() -> None:
    assert isinstance(m.decode(EXAMPLES["cmd_isolate"]), m.IsolateCmd)
    with pytest.raises(m.PayloadError, match=r"schema: unknown 'frftc\.nope/1'"):
        m.decode('{"schema": "frftc.nope/1"}')
    with pytest.raises(m.PayloadError, match="schema: unknown None"):
        m.decode("{}")


def test_command_verbs_and_models_agree() -> None:
    assert tuple(commands.COMMAND_MODELS) == keys.COMMAND_VERBS
    for verb, model in commands.COMMAND_MODELS.items():
        assert model.model_fields["cmd"].default == verb


def test_command_json_leaves_unset_options_out() -> None:
    assert json.loads(m.SetTopologyCmd(preset="line").to_json()) == {
        "schema": "frftc.cmd/1", "cmd": "set_topology", "preset": "line"}
    # ...and null is accepted for them on input
    decoded = m.decode_command(_cmd(cmd="set_topology", preset="line", edges=None))
    assert decoded == m.SetTopologyCmd(preset="line")


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-1000, 1000) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
_cmd_like = st.fixed_dictionaries(
    {"schema": st.sampled_from(["frftc.cmd/1", "frftc.cmd/2", "x"]),
     "cmd": st.sampled_from([*keys.COMMAND_VERBS, "fly"])},
    optional={"sysid": _json_values | st.integers(-5, 300), "preset": _json_values,
              "edges": _json_values, "pinned": _json_values, "drill": _json_values, "x": _json_values},
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.binary(max_size=64), _json_values.map(lambda v: json.dumps(v).encode()),
                 _cmd_like.map(lambda d: json.dumps(d).encode())))
def test_decode_command_raises_only_command_error(payload: bytes) -> None:
    try:
        cmd = m.decode_command(payload)
    except m.CommandError as exc:
        assert "\n" not in str(exc)
    else:
        assert m.decode_command(cmd.to_json()) == cmd


def test_protocol_payloads_import_neither_gcs_nor_zenoh() -> None:
    code = ("import sys, protocol.messages, protocol.keys\n"
            "print(','.join(sorted(m for m in ('gcs', 'zenoh', 'vehicle_sim') if m in sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
