# Host networking keeps the project's loopback-only defaults: the fleet binds 127.0.0.1:14561.. on
# the host and streams to 127.0.0.1:14550, where QGroundControl or MAVProxy on the host listens.
# Not exercised by CI (no Docker engine on the project's machines).
services:
  fleet:
    build: { context: .., dockerfile: docker/Dockerfile }
    network_mode: host
    command: ["vehicle-sim", "--count", "5", "--base-port", "14561", "--out", "127.0.0.1:14550"]
  table3:
    build: { context: .., dockerfile: docker/Dockerfile }
    volumes: ["../out:/out"]
    command: ["gcs", "offline", "table3", "--out", "/out/table3"]
