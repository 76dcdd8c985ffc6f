# Images of the cotransport services, one target per service, all from one build:
#
#   docker build --target pose_worker -t cotransport/pose_worker .
#   docker compose build            # every service of docker-compose.yml
#
# Stages: base (user, venv) -> deps (the dependencies pinned in pyproject.toml, without
# torch) -> deps-torch (+ torch, for the planner and predictor) ; build (a compiler: the
# project's wheel with its C extension) -> app / app-torch (the wheel installed, no compiler)
# -> the service targets, which differ only in COTRANSPORT_SERVICE.
#
# torch: pip takes it from ./wheels when the folder holds a wheel (deploy/podman/wheelhouse.sh
# puts the CPU build there), else from the index; the folder may be empty.
# Build for another base with --build-arg PYTHON_IMAGE=python:3.11-slim-bookworm@sha256:...
# The ROS 1 bridge needs Debian bookworm (its ROS 1 packages), hence the -bookworm tag.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    MPLBACKEND=Agg
# One unprivileged user for every service; /data holds results and recordings (volumes).
RUN groupadd --system --gid 10001 cotransport \
 && useradd --system --uid 10001 --gid cotransport --create-home --home-dir /home/cotransport \
        --shell /usr/sbin/nologin cotransport \
 && mkdir -p /data/results /data/recordings \
 && chown -R cotransport:cotransport /data \
 && python -m venv /opt/venv

# The requirement files, from pyproject.toml alone: a change of code never rebuilds the
# dependency layers below.
FROM base AS requirements
COPY pyproject.toml deploy/docker/requirements.py /tmp/
RUN python /tmp/requirements.py /tmp/pyproject.toml /requirements

FROM base AS deps
COPY --from=requirements /requirements/core.txt /requirements/
# pin's C++ headers (200 MB of Boost, Eigen, Pinocchio) only serve builds against it.
RUN pip install -r /requirements/core.txt \
 && rm -rf /opt/venv/lib/python3.11/site-packages/cmeel.prefix/include
# pin's libraries link the system's OpenMP runtime.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgomp1 \
 && rm -rf /var/lib/apt/lists/*

# The wheelhouse is mounted, not copied (no 190 MB wheel in a layer), so it is not part of
# the layer's cache key: after filling it where torch came from the index before, build
# with --no-cache once.
FROM deps AS deps-torch
COPY --from=requirements /requirements/torch.txt /requirements/
RUN --mount=type=bind,source=wheels,target=/wheels \
    pip install --find-links /wheels -r /requirements/torch.txt

FROM base AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*
COPY --from=requirements /requirements/build.txt /requirements/
RUN pip install -r /requirements/build.txt
COPY pyproject.toml README.md /src/
COPY src /src/src
COPY schemas /src/schemas
COPY services /src/services
RUN pip wheel --no-deps --no-build-isolation --wheel-dir /dist /src

# The wheel without its dependencies: they are in the layers below, torch only in app-torch.
# COPY, not a bind mount from the build stage: a builder may reuse a cached RUN whose
# mounted wheel has changed (buildah does), a COPY is keyed by the files' content.
FROM deps AS app
COPY --from=build /dist/ /tmp/dist/
RUN pip install --no-deps /tmp/dist/*.whl && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

FROM deps-torch AS app-torch
COPY --from=build /dist/ /tmp/dist/
RUN pip install --no-deps /tmp/dist/*.whl && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

# A Zenoh router in Python (no REST or storage plugins); the compose file runs eclipse/zenoh.
FROM app AS router
ENV COTRANSPORT_SERVICE=router COTRANSPORT_ZENOH_LISTEN=tcp/0.0.0.0:7447
EXPOSE 7447

FROM app AS pose_worker
ENV COTRANSPORT_SERVICE=pose_worker

FROM app AS sim
ENV COTRANSPORT_SERVICE=sim

FROM app AS recorder
ENV COTRANSPORT_SERVICE=recorder
VOLUME ["/data/recordings"]

FROM app-torch AS predictor
ENV COTRANSPORT_SERVICE=predictor

FROM app-torch AS planner
ENV COTRANSPORT_SERVICE=planner COTRANSPORT_HOST=0.0.0.0 COTRANSPORT_PORT=8000 \
    COTRANSPORT_DATA_DIR=/data/results
EXPOSE 8000
VOLUME ["/data/results"]
CMD ["serve"]

# The ROS 1 side of the bridge is Debian's (services/fetch_bridge/README.md); its control_msgs
# classes are generated, and ROS checked, at build time.
FROM app AS fetch_bridge
USER root
COPY services/fetch_bridge/apt-packages.txt /tmp/apt-packages.txt
RUN apt-get update \
 && grep -v '^\s*#' /tmp/apt-packages.txt | xargs apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /tmp/apt-packages.txt
USER cotransport
ENV COTRANSPORT_SERVICE=fetch_bridge
RUN python -m cotransport.services.fetch_bridge --robot build-check --check-ros
