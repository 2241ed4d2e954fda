# One image with both console scripts, `gcs` (ground station, Zenoh router) and `vehicle-sim` (the
# simulated fleet); docker/compose.yaml runs three services from it. Build from the repository root:
#   docker build -f docker/Dockerfile -t frftc-sitl .
# Not exercised by the test suite: the project's machines have no Docker engine
# (tests/test_docker_compose.py checks the compose file's commands against the package's CLIs).
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
# pyproject.toml names README.md as the package's readme: both are needed to build the wheel
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY gcs ./gcs
COPY vehicle_sim ./vehicle_sim
RUN pip install . && gcs --help > /dev/null && vehicle-sim --help > /dev/null
# tlogs and the event log (gcs serve writes logs/ under the working directory)
VOLUME ["/app/logs"]
# The offline reproduction by default; the compose services override the command.
CMD ["gcs", "offline", "table3", "--out", "/out/table3", "--no-plots"]
