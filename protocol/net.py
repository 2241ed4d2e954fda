"""Address vocabulary both sides share (pure, stdlib): ``HOST:PORT`` parsing and the loopback test.

The project's network rule: defaults, tests and examples talk to loopback only; a non-loopback address
needs an explicit ``allow_remote``. No DNS look-ups: a host is an IPv4 literal or ``localhost``.
"""

from __future__ import annotations

import ipaddress

__all__ = ["is_loopback_host", "parse_host_port"]


def is_loopback_host(host: str) -> bool:
    """True for ``localhost`` in any case (host names are case-insensitive, RFC 4343) and for an
    address in 127.0.0.0/8 or ``::1``, the IPv6 one also bracketed as in a URL or a Zenoh endpoint
    (``[::1]``). Names are not resolved: anything else, malformed brackets included, is remote."""
    h = host.lower()
    bracketed = h.startswith("[") and h.endswith("]")
    if bracketed:
        h = h[1:-1]
    if h == "localhost" and not bracketed:
        return True
    try:
        addr = ipaddress.ip_address(h)
    except ValueError:
        return False
    return addr.is_loopback and (addr.version == 6 or not bracketed)


def parse_host_port(text: str, allow_port_zero: bool = False) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (IPv4 address, port); ``localhost`` -> 127.0.0.1. No DNS look-ups.

    ``allow_port_zero``: a listening address may ask for an ephemeral port (0).
    """
    host, sep, port_s = text.strip().rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        addr = ipaddress.ip_address(host)
    except ValueError as exc:
        raise ValueError(f"host {host!r} must be an IPv4 address or 'localhost'") from exc
    if addr.version != 4:
        raise ValueError(f"host {host!r}: only IPv4 is supported")
    try:
        port = int(port_s)
    except ValueError as exc:
        raise ValueError(f"port {port_s!r} is not an integer") from exc
    lo = 0 if allow_port_zero else 1
    if not (lo <= port <= 65535):
        raise ValueError(f"port {port} outside {lo}..65535")
    return str(addr), port
