# Image with both console scripts (`gcs`, `vehicle-sim`). Build from the repository root:
#   docker build -f docker/Dockerfile -t frftc-sitl .
# Not exercised by CI: the project's CI machines have no Docker engine.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY protocol ./protocol
COPY gcs ./gcs
COPY vehicle_sim ./vehicle_sim
RUN pip install --no-cache-dir .
# Offline reproduction by default; override the command to run the fleet.
CMD ["gcs", "offline", "table3", "--out", "/out/table3", "--no-plots"]
