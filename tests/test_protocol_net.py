"""protocol.net.is_loopback_host: the one loopback rule of the fleet link, the vehicles and the Zenoh bus."""

import pytest

from gcs.bus.settings import BusConfigError, check_endpoints, parse_endpoint
from protocol.net import is_loopback_host

LOOPBACK = ["localhost", "LOCALHOST", "LocalHost", "127.0.0.1", "127.8.9.10", "::1", "[::1]",
            "0:0:0:0:0:0:0:1", "[0:0:0:0:0:0:0:1]"]
REMOTE = ["203.0.113.1", "198.51.100.7", "0.0.0.0", "::", "[::]", "2001:db8::1", "[2001:db8::1]",
          "example.org", "localhost.example.org", "", "[::1", "::1]", "[127.0.0.1]", "[localhost]"]


@pytest.mark.parametrize("host", LOOPBACK)
def test_loopback_in_every_spelling(host: str) -> None:
    assert is_loopback_host(host)


@pytest.mark.parametrize("host", REMOTE)
def test_anything_else_is_remote(host: str) -> None:
    assert not is_loopback_host(host)


@pytest.mark.parametrize("endpoint", ["tcp/LOCALHOST:7447", "tcp/[::1]:7447", "udp/127.0.0.1:0"])
def test_the_bus_applies_the_same_rule(endpoint: str) -> None:
    assert parse_endpoint(endpoint).loopback
    assert check_endpoints([endpoint], "listen", allow_remote=False) == [endpoint]


@pytest.mark.parametrize("endpoint", ["tcp/[::]:7447", "tcp/203.0.113.1:7447"])
def test_the_bus_refuses_remote_endpoints(endpoint: str) -> None:
    with pytest.raises(BusConfigError, match="not a loopback address"):
        check_endpoints([endpoint], "listen", allow_remote=False)
