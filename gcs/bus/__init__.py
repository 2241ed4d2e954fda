"""I/O: the ground station's Zenoh bus (eclipse-zenoh).

* :class:`Bus` -- the service side: publishers, the command and config queryables, resilience;
* :func:`send_command`, :func:`fetch_config` -- a client talking to a ground station;
* :func:`run_router` -- ``gcs router``;
* :class:`SessionSettings` -- endpoints and the loopback rule (no zenoh import).
"""

from gcs.bus.client import ConfigUnavailable, NoAnswer, client_session, fetch_config, send_command
from gcs.bus.core import Bus, BusStatus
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
    "Bus",
    "BusConfigError",
    "BusStatus",
    "ConfigUnavailable",
    "NoAnswer",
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
