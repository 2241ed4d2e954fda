"""Zenoh session settings: endpoints, the loopback rule and the configuration entries (no zenoh import).

Defaults follow the house network rule: an embedded peer listening on ``tcp/127.0.0.1:7447``,
multicast scouting off, nothing else. A non-loopback endpoint (another host, ``0.0.0.0``, ``[::]``,
a host name other than ``localhost``) is refused unless ``allow_remote`` is given.

Router loss, as measured with eclipse-zenoh 1.10 (see the README "Zenoh" section):

* peer + ``connect``: ``zenoh.open`` returns even when the router is absent, and the runtime keeps
  retrying the connect endpoints in the background (``connect/timeout_ms = -1``) with the
  ``connect/retry`` back-off; when the router dies (SIGKILL: the TCP link closes at once) and comes
  back, the peer reconnects and redeclares, and publishing resumes. ``connect/timeout_ms = 0`` means
  ONE attempt: a peer started before its router then never connects. We set -1, ``exit_on_failure``
  false, and a short back-off (250 ms doubling to 1 s) so publishing resumes within ~1 s.
* client: ``zenoh.open`` fails at once when the router is absent (``timeout_ms = 0``,
  ``exit_on_failure`` true) -- the bus retries the open itself -- and an open client session
  reconnects to a restarted router by itself.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from protocol.net import is_loopback_host

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
Mode = Literal["peer", "client"]
MODES: tuple[str, ...] = ("peer", "client")

#: Protocols whose address is host:port (the loopback rule applies).
NET_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
#: Protocols that never leave the machine.
LOCAL_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe"})

#: Back-off between connection attempts to a missing router (zenoh ``connect/retry``).
RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


class BusConfigError(ValueError):
    """Unusable bus settings (an endpoint, the mode, the network rule); the message says which."""


@dataclass(frozen=True)
class Endpoint:
    protocol: str
    host: str
    port: int | None
    text: str

    @property
    def loopback(self) -> bool:
        return self.protocol in LOCAL_PROTOCOLS or is_loopback_host(self.host)


def parse_endpoint(text: str) -> Endpoint:
    """``proto/host:port`` (``tcp/127.0.0.1:7447``, ``tcp/[::1]:7447``), zenoh metadata after ``?``/``#``
    ignored; BusConfigError naming the endpoint otherwise."""
    if not isinstance(text, str) or "/" not in text:
        raise BusConfigError(f"endpoint {text!r}: expected PROTOCOL/HOST:PORT, e.g. {DEFAULT_ENDPOINT}")
    proto, _, address = text.partition("/")
    address = address.split("?", 1)[0].split("#", 1)[0]
    if proto in LOCAL_PROTOCOLS:
        if not address:
            raise BusConfigError(f"endpoint {text!r}: missing the path after {proto}/")
        return Endpoint(proto, address, None, text)
    if proto not in NET_PROTOCOLS:
        known = ", ".join(sorted(NET_PROTOCOLS | LOCAL_PROTOCOLS))
        raise BusConfigError(f"endpoint {text!r}: unknown protocol {proto!r} (expected one of {known})")
    host, sep, port_s = address.rpartition(":")
    if not sep or not host:
        raise BusConfigError(f"endpoint {text!r}: expected {proto}/HOST:PORT")
    if host.startswith("[") != host.endswith("]"):
        raise BusConfigError(f"endpoint {text!r}: unbalanced brackets in {host!r}")
    if not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise BusConfigError(f"endpoint {text!r}: port must be an integer in 0..65535, got {port_s!r}")
    return Endpoint(proto, host, int(port_s), text)


def check_endpoints(endpoints: Iterable[str], role: str, allow_remote: bool) -> list[str]:
    """Parse every endpoint; refuse a non-loopback one unless ``allow_remote``. Returns the list."""
    out = []
    for text in endpoints:
        ep = parse_endpoint(text)
        if not ep.loopback and not allow_remote:
            raise BusConfigError(
                f"{role} endpoint {text!r} is not a loopback address (127.0.0.1, ::1, localhost); "
                "pass --allow-remote (allow_remote=True) to use the network"
            )
        out.append(text)
    return out


@dataclass(frozen=True)
class SessionSettings:
    """What a zenoh session of ours listens on and connects to. ``listen=None``: the embedded-peer
    default (``tcp/127.0.0.1:7447``) when there is nothing to connect to, nothing otherwise."""

    mode: str = "peer"
    listen: Sequence[str] | None = None
    connect: Sequence[str] = field(default_factory=tuple)
    allow_remote: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BusConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if isinstance(self.connect, str) or isinstance(self.listen, str):
            raise BusConfigError("listen/connect must be lists of endpoints, not one string")
        connect = check_endpoints(self.connect, "connect", self.allow_remote)
        if self.listen is None:
            listen = [DEFAULT_ENDPOINT] if self.mode == "peer" and not connect else []
        else:
            listen = check_endpoints(self.listen, "listen", self.allow_remote)
        if self.mode == "client":
            if listen:
                raise BusConfigError("a client does not listen: give no listen endpoints in client mode")
            if not connect:
                raise BusConfigError("client mode needs at least one connect endpoint")
        object.__setattr__(self, "listen", tuple(listen))
        object.__setattr__(self, "connect", tuple(connect))

    def entries(self) -> dict[str, Any]:
        """Configuration entries for ``zenoh.Config.insert_json5`` (key path -> JSON value)."""
        out: dict[str, Any] = {
            "mode": self.mode,
            "listen/endpoints": list(self.listen or ()),
            "connect/endpoints": list(self.connect),
            "scouting/multicast/enabled": False,
        }
        if self.mode == "peer":
            out["connect/timeout_ms"] = -1
            out["connect/exit_on_failure"] = False
            out["connect/retry"] = dict(RETRY)
            # Behind a router, talk to the router only: gossip would advertise our loopback listener
            # to peers on other hosts, where 127.0.0.1 means something else.
            if self.connect:
                out["scouting/gossip/enabled"] = False
        else:
            out["connect/timeout_ms"] = 0
            out["connect/exit_on_failure"] = True
        return out

    def describe(self) -> str:
        parts = [self.mode]
        if self.listen:
            parts.append("listen " + ",".join(self.listen))
        if self.connect:
            parts.append("connect " + ",".join(self.connect))
        return " ".join(parts)


def router_entries(listen: Sequence[str], connect: Sequence[str] = ()) -> dict[str, Any]:
    """Entries of a ``gcs router``: router mode, explicit listeners, multicast scouting off."""
    return {
        "mode": "router",
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
        "scouting/multicast/enabled": False,
    }
