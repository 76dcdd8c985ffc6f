# Images of the cotransport services, one target per service, all from one build:
#
#   docker build --target pose_worker -t cotransport/pose_worker .
#   docker compose build            # every service of docker-compose.yml
#
# Each image holds the base install and its role's extra only (pyproject.toml): the pose
# worker, the router and the Fetch bridge the base; sim + [sim] (MuJoCo); recorder +
# [recorder] (MCAP); predictor + [predictor] (torch); planner + [planner] (the API, figures,
# recordings, torch for checking the LSTM's weights of an experiment).
# Stages: base (user, venv) -> deps (the base install's pinned dependencies) -> deps-<role>
# (+ the role's extra) ; build (a compiler: the project's wheel with its C extension) -> the
# service targets: a deps stage with the wheel installed (no compiler).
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
# One unprivileged user for every service; /data holds results and recordings (volumes). The
# venv has no pip of its own (23 MB): the image's pip installs into it (pip --python).
RUN groupadd --system --gid 10001 cotransport \
 && useradd --system --uid 10001 --gid cotransport --create-home --home-dir /home/cotransport \
        --shell /usr/sbin/nologin cotransport \
 && mkdir -p /data/results /data/recordings \
 && chown -R cotransport:cotransport /data \
 && python -m venv --without-pip /opt/venv

# The requirement files, from pyproject.toml alone: a change of code never rebuilds the
# dependency layers below.
FROM base AS requirements
COPY pyproject.toml deploy/docker/requirements.py /tmp/
RUN python /tmp/requirements.py /tmp/pyproject.toml /requirements

FROM base AS deps
COPY --from=requirements /requirements/base.txt /requirements/
RUN pip --python /opt/venv/bin/python install -r /requirements/base.txt

FROM deps AS deps-sim
COPY --from=requirements /requirements/sim.txt /requirements/
RUN pip --python /opt/venv/bin/python install -r /requirements/sim.txt

FROM deps AS deps-recorder
COPY --from=requirements /requirements/recorder.txt /requirements/
RUN pip --python /opt/venv/bin/python install -r /requirements/recorder.txt

FROM deps AS deps-viz
COPY --from=requirements /requirements/viz.txt /requirements/
RUN pip --python /opt/venv/bin/python install -r /requirements/viz.txt

# The wheelhouse is mounted, not copied (no 190 MB wheel in a layer), so it is not part of
# the layer's cache key: after filling it where torch came from the index before, build
# with --no-cache once.
FROM deps AS deps-predictor
COPY --from=requirements /requirements/predictor.txt /requirements/
RUN --mount=type=bind,source=wheels,target=/wheels \
    pip --python /opt/venv/bin/python install --find-links /wheels \
        -r /requirements/predictor.txt

FROM deps-predictor AS deps-planner
COPY --from=requirements /requirements/planner.txt /requirements/
RUN --mount=type=bind,source=wheels,target=/wheels \
    pip --python /opt/venv/bin/python install --find-links /wheels \
        -r /requirements/planner.txt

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

# Each role: its deps stage with the wheel installed without dependencies. COPY, not a bind
# mount from the build stage: a builder may reuse a cached RUN whose mounted wheel has
# changed (buildah does), a COPY is keyed by the files' content.
FROM deps AS app
COPY --from=build /dist/ /tmp/dist/
RUN pip --python /opt/venv/bin/python install --no-deps /tmp/dist/*.whl \
 && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

FROM deps-sim AS app-sim
COPY --from=build /dist/ /tmp/dist/
RUN pip --python /opt/venv/bin/python install --no-deps /tmp/dist/*.whl \
 && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

FROM deps-recorder AS app-recorder
COPY --from=build /dist/ /tmp/dist/
RUN pip --python /opt/venv/bin/python install --no-deps /tmp/dist/*.whl \
 && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

FROM deps-viz AS app-viz
COPY --from=build /dist/ /tmp/dist/
RUN pip --python /opt/venv/bin/python install --no-deps /tmp/dist/*.whl \
 && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

FROM deps-predictor AS app-predictor
COPY --from=build /dist/ /tmp/dist/
RUN pip --python /opt/venv/bin/python install --no-deps /tmp/dist/*.whl \
 && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

FROM deps-planner AS app-planner
COPY --from=build /dist/ /tmp/dist/
RUN pip --python /opt/venv/bin/python install --no-deps /tmp/dist/*.whl \
 && rm -rf /tmp/dist
USER cotransport
WORKDIR /data
ENTRYPOINT ["python", "-m", "cotransport.apps.entrypoint"]

# A Zenoh router in Python (no REST or storage plugins); the compose file runs eclipse/zenoh.
FROM app AS router
ENV COTRANSPORT_SERVICE=router COTRANSPORT_ZENOH_LISTEN=tcp/0.0.0.0:7447
EXPOSE 7447

FROM app AS pose_worker
ENV COTRANSPORT_SERVICE=pose_worker

FROM app-sim AS sim
ENV COTRANSPORT_SERVICE=sim

FROM app-recorder AS recorder
ENV COTRANSPORT_SERVICE=recorder
VOLUME ["/data/recordings"]

FROM app-predictor AS predictor
ENV COTRANSPORT_SERVICE=predictor

# The live view (Foxglove's WebSocket protocol, no authentication): publish its port on the
# host's loopback only.
FROM app-viz AS viz
ENV COTRANSPORT_SERVICE=viz
EXPOSE 8765

FROM app-planner AS planner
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
