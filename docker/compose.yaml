# The live set-up in three containers from one image (docker/Dockerfile):
#   router  `gcs router`        the Zenoh router, tcp/127.0.0.1:7447
#   fleet   `vehicle-sim`       five simulated vehicles streaming MAVLink to 127.0.0.1:14550
#   gcs     `gcs serve`         the ground station: listens on 127.0.0.1:14550 (its default), flies the
#                               formation, publishes on Zenoh through the router
# Run from the repository root:  docker compose -f docker/compose.yaml up --build
# Watch from another shell:      docker compose -f docker/compose.yaml exec gcs \
#                                    gcs watch --connect tcp/127.0.0.1:7447 --credentials /credentials
# Command it:                    docker compose -f docker/compose.yaml exec gcs \
#                                    gcs cmd isolate 3 --connect tcp/127.0.0.1:7447 --credentials /credentials
#
# Credentials: the router creates the command plane's credentials on its first start in the
# `credentials` volume (mode 0600; zenoh user/password + access control by role, gcs/bus/auth.py);
# `gcs serve` and the tools in the `gcs` container read the same volume. Rotate them with
# `docker compose ... exec gcs gcs credentials rotate --credentials /credentials`, then restart
# `router` and `gcs`.
#
# Loopback only (the project's network rule): `fleet` and `gcs` join the network namespace of
# `router` (network_mode "service:router"), so the three containers share one 127.0.0.1 and nothing
# binds or publishes a non-loopback address. No ports are published to the host; to reach the
# services from the host instead, run every service with `network_mode: host`.
# Not exercised by the test suite (no Docker engine on the project's machines);
# tests/test_docker_compose.py checks that every command below parses with the package's own CLI.

x-image: &image
  image: frftc-sitl:latest
  build: { context: .., dockerfile: docker/Dockerfile }

services:
  router:
    <<: *image
    volumes: ["credentials:/credentials"]
    command: ["gcs", "router", "--listen", "tcp/127.0.0.1:7447", "--credentials", "/credentials"]

  fleet:
    <<: *image
    network_mode: "service:router"
    depends_on: [router]
    command: ["vehicle-sim", "--count", "5", "--out", "127.0.0.1:14550"]

  gcs:
    <<: *image
    network_mode: "service:router"
    depends_on: [router, fleet]
    volumes: ["../logs:/app/logs", "credentials:/credentials"]
    command: ["gcs", "serve", "--zenoh-connect", "tcp/127.0.0.1:7447", "--no-forward",
              "--credentials", "/credentials"]

volumes:
  credentials: {}
