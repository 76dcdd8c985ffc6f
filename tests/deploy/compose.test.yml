# The compose deployment as tested on machines that reach no registry: the shipped file
# with only the router swapped, for a Python process in Zenoh router mode from the project's
# image (`cotransport-router`), reading the same deploy/zenoh/router.json5. Paths are
# relative to the project directory (the first file's, the repository root).
services:
  router:
    build:
      context: .
      dockerfile: Dockerfile
      target: router
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/router:${COTRANSPORT_TAG:-latest}
    command: []
    environment:
      COTRANSPORT_ZENOH_CONFIG: /etc/zenoh/router.json5
    read_only: true
    healthcheck:
      # !override: a list given here replaces the shipped one instead of extending it.
      test: !override ["CMD", "python", "-m", "cotransport.apps.entrypoint", "--health"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s
