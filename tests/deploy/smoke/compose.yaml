# Smoke test of the podman toolchain: a Zenoh router (a Python process in router mode), a
# client doing one put/get round trip through it by service name, and an idle service that
# only stops promptly on `down` thanks to `init: true` (Python as PID 1 ignores SIGTERM).
name: cotransport-smoke

services:
  router:
    build: .
    image: localhost/cotransport-smoke:latest
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "127.0.0.1:${SMOKE_ROUTER_PORT:-17447}:7447"

  client:
    image: localhost/cotransport-smoke:latest
    command: ["client", "--connect", "tcp/router:7447", "--deadline-s", "30"]
    depends_on:
      - router
    restart: "no"

  idle:
    image: localhost/cotransport-smoke:latest
    init: true
    entrypoint: ["python", "-c", "import time; time.sleep(3600)"]
