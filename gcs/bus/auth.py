"""The command plane's credentials: Zenoh user/password authentication, access control by role, and
the service's identity (no zenoh import: this module only builds configuration and checks MACs).

On first start ``gcs serve`` creates ``<dir>/zenoh-credentials.json`` (mode 0600, the directory 0700;
``<dir>`` defaults to ``$XDG_CONFIG_HOME/frftc``, else ``~/.config/frftc``) and the zenoh dictionary
``<dir>/zenoh-users.txt`` (0600) derived from it. The ``gcs`` tools on the same account read the file by
themselves, as Jupyter's clients read its token.

Roles (zenoh usernames; the service's own session is ``service``):

* ``watch``: subscribe to ``formation/*/**`` and query ``config``; no put, no command;
* ``operate``: watch + query ``cmd/set_topology``, ``cmd/isolate``, ``cmd/rejoin``;
* ``drill``: watch + query ``cmd/drill``.

Enforced by zenoh itself: a session without the right password cannot open a transport to the
service's peer (or a ``gcs router`` started with the same file), and the access-control rules
(``default_permission: deny``) drop every message a role is not given: a put on a formation key, a
queryable declared on ``cmd/**``, a query to a verb of another role.

Identity: the file also holds a random ``service_key``. Every sample the service publishes carries
an attachment ``MAC(service_key, key || payload)`` and every command reply a ``service_mac`` field,
``MAC(service_key, nonce || reply)`` for the nonce the tool attached to its query, so a tool tells
the real service from an impostor bound to its endpoint or a rogue queryable (they lack the key).
At start the service writes its zenoh id into the file (``service.zid``), which the tools print next
to a failed check.

Rotation: ``gcs credentials rotate`` (new passwords and key, same paths), then restart ``gcs serve``
(and ``gcs router``): zenoh reads the dictionary once, at open.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import secrets
import stat
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

from protocol.commands import CommandReply

SCHEMA: Final = "frftc.zenoh-credentials/1"
FILE_NAME: Final = "zenoh-credentials.json"
DICTIONARY_NAME: Final = "zenoh-users.txt"
SERVICE_USER: Final = "service"
ROLES: Final = ("watch", "operate", "drill")
USERS: Final = (SERVICE_USER, *ROLES)
#: Command verbs each role may send (``cmd/<verb>``).
ROLE_VERBS: Final[Mapping[str, tuple[str, ...]]] = {
    "watch": (),
    "operate": ("set_topology", "isolate", "rejoin"),
    "drill": ("drill",),
}
MAC_BYTES: Final = 16
ATTACHMENT_PREFIX: Final = b"frftc-mac1:"
NONCE_BYTES: Final = 16


class AuthError(ValueError):
    """Missing, unreadable, unsafe or malformed credentials; the message names the file and the fix."""


def default_dir(environ: Mapping[str, str] | None = None) -> Path:
    """``$XDG_CONFIG_HOME/frftc``, else ``~/.config/frftc``."""
    env = os.environ if environ is None else environ
    base = env.get("XDG_CONFIG_HOME") or str(Path(env.get("HOME") or Path.home()) / ".config")
    return Path(base) / "frftc"


def resolve_dir(directory: str | os.PathLike[str] | None) -> Path:
    return default_dir() if directory is None else Path(directory)


@dataclass(frozen=True)
class Credentials:
    """The content of the credentials file. ``passwords``: user -> password (a role-limited copy holds
    only some users); ``service_key``: the MAC key of the service's identity."""

    path: Path
    passwords: Mapping[str, str]
    service_key: bytes
    created_unix_s: float
    service: Mapping[str, Any] = field(default_factory=dict)

    @property
    def directory(self) -> Path:
        return self.path.parent

    @property
    def dictionary_path(self) -> Path:
        return self.path.parent / DICTIONARY_NAME

    @property
    def service_zid(self) -> str | None:
        zid = self.service.get("zid")
        return zid if isinstance(zid, str) else None

    def password(self, user: str) -> str:
        try:
            return self.passwords[user]
        except KeyError:
            raise AuthError(f"{self.path}: no password for user {user!r} (this file holds "
                            f"{', '.join(sorted(self.passwords)) or 'no user'})") from None

    def to_json(self) -> dict[str, Any]:
        return {"schema": SCHEMA, "created_unix_s": self.created_unix_s, "users": dict(self.passwords),
                "service_key": self.service_key.hex(), "service": dict(self.service)}


# --------------------------------------------------------------------------------------- the file
def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically with mode 0600 (a temp file in the same directory, renamed)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _private_dir(directory: Path) -> None:
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise AuthError(f"cannot create the credentials directory {directory}: "
                        f"{exc.strerror or exc}") from None


def _new(path: Path) -> Credentials:
    return Credentials(path=path, passwords={u: secrets.token_urlsafe(24) for u in USERS},
                       service_key=secrets.token_bytes(32), created_unix_s=time.time())


def save(creds: Credentials) -> Credentials:
    """Write the credentials file and the zenoh dictionary (both 0600)."""
    _private_dir(creds.directory)
    try:
        _write_private(creds.path, json.dumps(creds.to_json(), indent=2) + "\n")
        _write_private(creds.dictionary_path,
                       "".join(f"{u}:{pw}\n" for u, pw in sorted(creds.passwords.items())))
    except OSError as exc:
        raise AuthError(f"cannot write {creds.path}: {exc.strerror or exc}") from None
    return creds


def load(directory: str | os.PathLike[str] | None = None) -> Credentials:
    """The credentials of ``directory`` (default :func:`default_dir`); AuthError when missing, readable
    by others (mode not 0600-or-stricter) or malformed."""
    path = resolve_dir(directory) / FILE_NAME
    try:
        st = path.stat()
        raw = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AuthError(f"no credentials at {path} (gcs serve creates them on its first start; "
                        "or pass --credentials DIR)") from None
    except OSError as exc:
        raise AuthError(f"cannot read {path}: {exc.strerror or exc}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AuthError(f"{path} is readable by other users (mode {stat.S_IMODE(st.st_mode):04o}); "
                        f"chmod 600 {path} or rotate the credentials")
    try:
        obj = json.loads(raw)
        if not isinstance(obj, dict) or obj.get("schema") != SCHEMA:
            raise ValueError(f"schema is not {SCHEMA!r}")
        users = obj["users"]
        if not isinstance(users, dict) or not users or not all(
                isinstance(k, str) and isinstance(v, str) and v and ":" not in k for k, v in users.items()):
            raise ValueError("users must map user names to non-empty passwords")
        key = bytes.fromhex(obj["service_key"])
        if len(key) < 16:
            raise ValueError("service_key is shorter than 16 bytes")
        service = obj.get("service") or {}
        if not isinstance(service, dict):
            raise ValueError("service must be an object")
        return Credentials(path=path, passwords=users, service_key=key,
                           created_unix_s=float(obj.get("created_unix_s", 0.0)), service=service)
    except (ValueError, KeyError, TypeError) as exc:
        raise AuthError(f"{path}: not a credentials file ({exc}); rotate them: gcs credentials rotate "
                        f"--credentials {path.parent}") from None


def ensure(directory: str | os.PathLike[str] | None = None) -> tuple[Credentials, bool]:
    """Load the credentials of ``directory``, creating them when there are none; (credentials, created).
    The dictionary is rewritten from the file every time (it is derived)."""
    path = resolve_dir(directory) / FILE_NAME
    if not path.exists():
        return save(_new(path)), True
    creds = load(path.parent)
    missing = [u for u in USERS if u not in creds.passwords]
    if missing:
        raise AuthError(f"{path}: a role-limited copy (no {', '.join(missing)}) cannot run a service")
    return save(creds), False


def rotate(directory: str | os.PathLike[str] | None = None) -> Credentials:
    """New passwords and service key in the same files (running services keep the old ones until
    they restart)."""
    return save(_new(resolve_dir(directory) / FILE_NAME))


def export_role(creds: Credentials, role: str, out: Path) -> Credentials:
    """A copy holding only ``role``'s password (and the service key, to verify replies and samples),
    for a person who should have that role only."""
    if role not in ROLES:
        raise AuthError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    copy = replace(creds, path=out / FILE_NAME, passwords={role: creds.password(role)})
    _private_dir(out)
    try:
        _write_private(copy.path, json.dumps(copy.to_json(), indent=2) + "\n")
    except OSError as exc:
        raise AuthError(f"cannot write {copy.path}: {exc.strerror or exc}") from None
    return copy


def record_service(creds: Credentials, **service: Any) -> Credentials:
    """Write the running service's identity (zid, endpoints, pid, start time) into the file."""
    updated = replace(creds, service={k: v for k, v in service.items() if v is not None})
    try:
        _write_private(creds.path, json.dumps(updated.to_json(), indent=2) + "\n")
    except OSError as exc:
        raise AuthError(f"cannot write {creds.path}: {exc.strerror or exc}") from None
    return updated


def role_for(creds: Credentials, verb: str | None) -> str:
    """The role a tool uses: the one allowed ``verb`` (None: watch), or any role the file holds that can
    (a role-limited copy)."""
    if verb is None:
        wanted = [r for r in ROLES if r in creds.passwords]
        return "watch" if "watch" in creds.passwords else (wanted[0] if wanted else "watch")
    return next((r for r, verbs in ROLE_VERBS.items() if verb in verbs), "operate")


# ----------------------------------------------------------------------------- zenoh configuration
def client_entries(creds: Credentials, user: str) -> dict[str, Any]:
    """The ``transport/auth/usrpwd`` entry of a tool's session."""
    return {"transport/auth/usrpwd": {"user": user, "password": creds.password(user)}}


def _rules(prefix: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
    f = f"{prefix}/*"
    rules: list[dict[str, Any]] = [
        {"id": "watch-subscribe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber"], "key_exprs": [f"{f}/**"]},
        {"id": "watch-receive", "permission": "allow", "flows": ["egress"], "messages": ["put"],
         "key_exprs": [f"{f}/**"]},
        {"id": "watch-config", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [f"{f}/config"]},
        {"id": "replies", "permission": "allow", "flows": ["egress"], "messages": ["reply"],
         "key_exprs": [f"{f}/config", f"{f}/cmd/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "watchers", "usernames": list(ROLES)}]
    policies: list[dict[str, Any]] = [
        {"id": "watch", "rules": ["watch-subscribe", "watch-receive", "watch-config", "replies"],
         "subjects": ["watchers"]}]
    for role, verbs in ROLE_VERBS.items():
        if not verbs:
            continue
        rules.append({"id": f"{role}-commands", "permission": "allow", "flows": ["ingress"],
                      "messages": ["query"], "key_exprs": [f"{f}/cmd/{v}" for v in verbs]})
        subjects.append({"id": f"{role}-role", "usernames": [role]})
        policies.append({"id": role, "rules": [f"{role}-commands"], "subjects": [f"{role}-role"]})
    return rules, subjects, policies


def access_control(prefix: str = "formation", *, service_remote: bool = False) -> dict[str, Any]:
    """The ``access_control`` section: deny by default, each role's messages allowed on
    ``<prefix>/*/...``. ``service_remote``: the service is a remote session too (a router's rules):
    its user may publish, declare the queryables and receive the queries."""
    rules, subjects, policies = _rules(prefix)
    if service_remote:
        rules.append({"id": "service-all", "permission": "allow", "flows": ["ingress", "egress"],
                      "messages": ["put", "delete", "declare_subscriber", "declare_queryable", "query",
                                   "reply", "liveliness_token", "declare_liveliness_subscriber",
                                   "liveliness_query"],
                      "key_exprs": [f"{prefix}/**"]})
        subjects.append({"id": "service-user", "usernames": [SERVICE_USER]})
        policies.append({"id": "service", "rules": ["service-all"], "subjects": ["service-user"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def service_entries(creds: Credentials, *, listens: bool) -> dict[str, Any]:
    """Entries of the service's session. Listening (embedded peer): the dictionary and the access
    control live here. Joining a router: only the service's own user (the router holds the rules)."""
    usrpwd: dict[str, Any] = {"user": SERVICE_USER, "password": creds.password(SERVICE_USER)}
    out: dict[str, Any] = {}
    if listens:
        usrpwd["dictionary_file"] = str(creds.dictionary_path.resolve())
        out["access_control"] = access_control()
    out["transport/auth/usrpwd"] = usrpwd
    return out


def router_entries(creds: Credentials) -> dict[str, Any]:
    """Entries of a ``gcs router`` holding the dictionary and the rules for every formation."""
    return {"transport/auth/usrpwd": {"user": SERVICE_USER, "password": creds.password(SERVICE_USER),
                                      "dictionary_file": str(creds.dictionary_path.resolve())},
            "access_control": access_control(service_remote=True)}


# ------------------------------------------------------------------------------------- identity
def _mac(key: bytes, *parts: bytes) -> bytes:
    h = hmac.new(key, digestmod=hashlib.sha256)
    for p in parts:
        h.update(len(p).to_bytes(4, "big"))
        h.update(p)
    return h.digest()[:MAC_BYTES]


def sample_attachment(key: bytes, key_expr: str, payload: bytes) -> bytes:
    """The attachment of a sample the service publishes on ``key_expr``."""
    return ATTACHMENT_PREFIX + _mac(key, b"sample", key_expr.encode(), payload).hex().encode()


def _reply_mac(key: bytes, nonce: bytes, reply: CommandReply) -> str:
    body = reply.model_copy(update={"service_mac": None}).to_json()
    return _mac(key, b"reply", nonce, body).hex()


def sign_reply(key: bytes, nonce: bytes, reply: CommandReply) -> CommandReply:
    """``reply`` with its ``service_mac`` for the query's ``nonce`` (replies that are errors carry no
    zenoh attachment, so the MAC travels in the payload)."""
    return reply.model_copy(update={"service_mac": _reply_mac(key, nonce, reply)})


def reply_genuine(key: bytes, nonce: bytes, reply: CommandReply) -> bool:
    return reply.service_mac is not None and hmac.compare_digest(reply.service_mac,
                                                                 _reply_mac(key, nonce, reply))


def _check(expected: bytes, attachment: bytes | None) -> bool:
    return attachment is not None and hmac.compare_digest(expected, attachment)


def verify_sample(key: bytes, key_expr: str, payload: bytes, attachment: bytes | None) -> bool:
    return _check(sample_attachment(key, key_expr, payload), attachment)


def new_nonce() -> bytes:
    return secrets.token_bytes(NONCE_BYTES)
