"""gcs.bus.auth and gcs.bus.limits without zenoh: the credentials file (creation, mode, rotation,
role copies, refusals), the access-control rules, the service's MACs, rate limits and the summary of
refused commands (time injected)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from gcs.bus import auth
from gcs.bus.limits import CommandLimiter, RefusalSummary, TokenBucket
from protocol.commands import CommandReply


def test_first_start_creates_a_private_file_and_the_dictionary(tmp_path: Path) -> None:
    d = tmp_path / "cfg" / "frftc"
    creds, created = auth.ensure(d)
    assert created and creds.path == d / auth.FILE_NAME
    assert d.stat().st_mode & 0o777 == 0o700
    for f in (creds.path, creds.dictionary_path):
        assert f.stat().st_mode & 0o777 == 0o600
    assert set(creds.passwords) == set(auth.USERS) and len(set(creds.passwords.values())) == 4
    lines = creds.dictionary_path.read_text().splitlines()
    assert sorted(lines) == sorted(f"{u}:{p}" for u, p in creds.passwords.items())
    again, created = auth.ensure(d)  # the second start reads them back
    assert not created and again.passwords == creds.passwords and again.service_key == creds.service_key


def test_the_default_directory_follows_xdg_config_home(tmp_path: Path) -> None:
    assert auth.default_dir({"XDG_CONFIG_HOME": str(tmp_path)}) == tmp_path / "frftc"
    assert auth.default_dir({"HOME": str(tmp_path)}) == tmp_path / ".config" / "frftc"


def test_a_file_readable_by_others_missing_or_malformed_is_refused_with_the_fix(tmp_path: Path) -> None:
    with pytest.raises(auth.AuthError, match=r"no credentials at .*gcs serve creates them"):
        auth.load(tmp_path / "none")
    creds, _ = auth.ensure(tmp_path)
    os.chmod(creds.path, 0o644)
    with pytest.raises(auth.AuthError, match=r"readable by other users .*0644.*chmod 600"):
        auth.load(tmp_path)
    os.chmod(creds.path, 0o600)
    creds.path.write_text('{"schema": "frftc.zenoh-credentials/1", "users": {}}')
    with pytest.raises(auth.AuthError, match=r"not a credentials file .*gcs credentials rotate"):
        auth.load(tmp_path)


def test_rotation_replaces_every_password_and_the_key(tmp_path: Path) -> None:
    old, _ = auth.ensure(tmp_path)
    new = auth.rotate(tmp_path)
    assert all(new.passwords[u] != old.passwords[u] for u in auth.USERS)
    assert new.service_key != old.service_key
    assert auth.load(tmp_path).passwords == new.passwords
    assert old.passwords["operate"] not in new.dictionary_path.read_text()
    assert new.path.stat().st_mode & 0o777 == 0o600


def test_a_role_copy_holds_that_role_only_and_cannot_run_a_service(tmp_path: Path) -> None:
    creds, _ = auth.ensure(tmp_path / "full")
    copy = auth.export_role(creds, "watch", tmp_path / "watcher")
    loaded = auth.load(copy.directory)
    assert set(loaded.passwords) == {"watch"} and loaded.service_key == creds.service_key
    assert auth.role_for(loaded, None) == "watch"
    with pytest.raises(auth.AuthError, match="no password for user 'operate'"):
        auth.client_entries(loaded, auth.role_for(loaded, "isolate"))
    with pytest.raises(auth.AuthError, match="role-limited copy"):
        auth.ensure(copy.directory)


def test_the_service_identity_is_recorded_in_the_file(tmp_path: Path) -> None:
    creds, _ = auth.ensure(tmp_path)
    auth.record_service(creds, zid="abc123", formation_id="f", listen=["tcp/127.0.0.1:7447"], pid=1)
    loaded = auth.load(tmp_path)
    assert loaded.service_zid == "abc123" and loaded.service["listen"] == ["tcp/127.0.0.1:7447"]
    assert loaded.path.stat().st_mode & 0o777 == 0o600


def test_access_control_denies_by_default_and_gives_each_role_its_verbs() -> None:
    acl = auth.access_control()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["id"]: p for p in acl["policies"]}
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}

    def allowed(user: str, message: str, flow: str) -> set[str]:
        out: set[str] = set()
        for p in policies.values():
            if any(user in subjects[s] for s in p["subjects"]):
                for rid in p["rules"]:
                    r = rules[rid]
                    if message in r["messages"] and flow in r["flows"]:
                        out |= set(r["key_exprs"])
        return out

    assert allowed("watch", "query", "ingress") == {"formation/*/config"}
    assert allowed("operate", "query", "ingress") == {"formation/*/config", "formation/*/cmd/set_topology",
                                                      "formation/*/cmd/isolate", "formation/*/cmd/rejoin"}
    assert allowed("drill", "query", "ingress") == {"formation/*/config", "formation/*/cmd/drill"}
    for user in auth.ROLES:  # nobody but the service publishes or declares queryables
        assert allowed(user, "put", "ingress") == set()
        assert allowed(user, "declare_queryable", "ingress") == set()
    router = auth.access_control(service_remote=True)
    assert any("service" in s["usernames"] for s in router["subjects"])


def test_sample_and_reply_macs_check_key_payload_and_nonce() -> None:
    key, other = os.urandom(32), os.urandom(32)
    att = auth.sample_attachment(key, "formation/f/state/3", b"{}")
    assert auth.verify_sample(key, "formation/f/state/3", b"{}", att)
    assert not auth.verify_sample(other, "formation/f/state/3", b"{}", att)
    assert not auth.verify_sample(key, "formation/f/state/4", b"{}", att)
    assert not auth.verify_sample(key, "formation/f/state/3", b"{ }", att)
    assert not auth.verify_sample(key, "formation/f/state/3", b"{}", None)
    nonce = auth.new_nonce()
    reply = auth.sign_reply(key, nonce, CommandReply.failure("isolate", "sysid 1 is the leader"))
    wire = CommandReply.from_json(reply.to_json())  # what the tool decodes
    assert auth.reply_genuine(key, nonce, wire)
    assert not auth.reply_genuine(key, auth.new_nonce(), wire)  # a replayed reply
    assert not auth.reply_genuine(other, nonce, wire)
    forged = wire.model_copy(update={"ok": True, "error": None})
    assert not auth.reply_genuine(key, nonce, forged)
    assert "service_mac" not in json.loads(CommandReply.success("isolate").to_json())


def test_token_bucket_allows_the_burst_then_the_rate() -> None:
    b = TokenBucket(2.0, 5)
    assert [b.take(0.0) for _ in range(6)] == [True] * 5 + [False]
    assert b.take(0.49) is False and b.take(0.5) is True  # one token per 0.5 s
    assert sum(b.take(10.0) for _ in range(10)) == 5  # never more than the burst after a pause


def test_the_limiter_keeps_one_bucket_per_role() -> None:
    lim = CommandLimiter({"operate": (1.0, 2), "drill": (1.0, 1)})
    assert [lim.allow("isolate", 0.0), lim.allow("set_topology", 0.0), lim.allow("rejoin", 0.0)] == \
        [True, True, False]
    assert lim.allow("drill", 0.0) and not lim.allow("drill", 0.0)  # its own bucket, not operate's


def test_refusals_are_summarised_once_per_interval_with_counts() -> None:
    s = RefusalSummary(5.0)
    assert s.due(0.0) is None
    s.add("isolate", "rate limited", 0.0)
    first = s.due(0.0)  # the first refusal is reported at once
    assert first is not None and first.count == 1
    for i in range(500):
        reason = "rate limited" if i % 5 else f"bad value {i}"
        s.add("set_topology" if i % 2 else "drill", reason, 1.0 + i / 1000)
    assert s.due(2.0) is None  # within the interval: nothing
    second = s.due(5.0)
    assert second is not None and second.count == 500
    assert second.by_verb == {"set_topology": 250, "drill": 250}
    assert second.by_reason["rate limited"] == 400 and len(second.by_reason) <= RefusalSummary.MAX_REASONS + 1
    assert "500 command(s) refused" in second.text()
    assert s.due(20.0) is None  # nothing new
    s.add(None, "x", 21.0)
    flushed = s.due(21.0, flush=True)
    assert flushed is not None and flushed.by_verb == {"?": 1}
