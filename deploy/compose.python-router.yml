# For hosts that cannot pull eclipse/zenoh (no registry, an offline machine): the router as
# a Python process in Zenoh router mode, from the project's own image (`cotransport-router`,
# no REST or storage plugins), reading the same deploy/zenoh/*.json5. Give it last, after
# any other file (it replaces the router's command):
#
#   docker compose -f docker-compose.yml -f deploy/compose.python-router.yml --parallel 1 build
#   docker compose -f docker-compose.yml -f deploy/compose.python-router.yml up -d
#   docker compose -f docker-compose.yml -f deploy/compose.tls.yml \
#       -f deploy/compose.python-router.yml up -d            # with TLS
#
# (podman-compose takes the same arguments.) It runs as the image's user, uid 10001, like
# zenohd in docker-compose.yml: with TLS, router.key must be readable by that uid.
# Paths are relative to the project directory (the first file's, the repository root).
services:
  router:
    build:
      context: .
      dockerfile: Dockerfile
      target: router
      args:
        PYTHON_IMAGE: ${COTRANSPORT_PYTHON_IMAGE:-python:3.11-slim-bookworm}
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/router:${COTRANSPORT_TAG:-latest}
    # The image's entrypoint; the config file comes from COTRANSPORT_ZENOH_CONFIG, which
    # docker-compose.yml (router.json5) or compose.tls.yml (router-tls.json5) sets.
    command: []
    healthcheck:
      # !override: a list given here replaces the shipped one instead of extending it.
      test: !override ["CMD", "python", "-m", "cotransport.apps.entrypoint", "--health"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s
