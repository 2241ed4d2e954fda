"""I/O: the ground station's Zenoh bus (eclipse-zenoh).

* :class:`Bus` -- the service side: publishers, the command and config queryables, resilience;
* :func:`send_command`, :func:`fetch_config` -- a client talking to a ground station;
* :func:`run_router` -- ``gcs router``;
* :class:`SessionSettings` -- endpoints and the loopback rule (no zenoh import);
* :mod:`gcs.bus.auth` -- credentials, roles, access control, the service's identity (no zenoh import).
"""

from gcs.bus.auth import AuthError, Credentials
from gcs.bus.client import (
    ConfigUnavailable,
    NoAnswer,
    NotTheService,
    client_session,
    fetch_config,
    send_command,
)
from gcs.bus.core import Bus, BusStartError, BusStatus
from gcs.bus.router import RouterError, run_router
from gcs.bus.settings import (
    DEFAULT_ENDPOINT,
    DEFAULT_PORT,
    BusConfigError,
    SessionSettings,
    check_endpoints,
    parse_endpoint,
)
from gcs.bus.zutil import zenoh_config

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_PORT",
    "AuthError",
    "Bus",
    "BusConfigError",
    "BusStartError",
    "BusStatus",
    "ConfigUnavailable",
    "Credentials",
    "NoAnswer",
    "NotTheService",
    "RouterError",
    "SessionSettings",
    "check_endpoints",
    "client_session",
    "fetch_config",
    "parse_endpoint",
    "run_router",
    "send_command",
    "zenoh_config",
]
