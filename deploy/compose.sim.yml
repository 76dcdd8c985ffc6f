# Simulators on another machine, for experiments: clients of the central router over mutual
# TLS (deploy/compose.tls.yml there). Each replica owns the robot namespaces of its id (its
# container's host name); the API spreads an experiment's batches over every live simulator,
# two at a time on each (COTRANSPORT_BATCHES_IN_FLIGHT), so a host added takes its share. A
# simulator host holds a certificate of common name sim (the services' role: it publishes
# robot states):
#
#   deploy/tls/make-certs.sh sim@sim-b                      # on the machine with the CA
#   # copy ca.pem, sim-b.pem, sim-b.key to this host's deploy/tls/certs/, then
#   sudo chown 10001 deploy/tls/certs/sim-b.key              # the image's user reads it
#   export COTRANSPORT_ROUTER=tls/planner-host.lan:7448 COTRANSPORT_TLS_NODE=sim-b
#   docker compose -f deploy/compose.sim.yml --parallel 1 build
#   COTRANSPORT_SIM_REPLICAS=2 docker compose -f deploy/compose.sim.yml up -d
#
# The router's name (planner-host.lan) must be among its certificate's names.
name: cotransport-sims

x-tls-file: &tls-file
  type: bind
  read_only: true
  bind: { create_host_path: false }

services:
  sim:
    build:
      context: ..
      dockerfile: Dockerfile
      target: sim
      args:
        PYTHON_IMAGE: ${COTRANSPORT_PYTHON_IMAGE:-python:3.11-slim-bookworm}
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/sim:${COTRANSPORT_TAG:-latest}
    command: ["--id", "auto"]
    environment:
      COTRANSPORT_ZENOH_CONNECT: ${COTRANSPORT_ROUTER:?set COTRANSPORT_ROUTER, e.g. tls/planner-host.lan:7448}
      COTRANSPORT_ZENOH_CONFIG: /etc/cotransport/client-tls.json5
    volumes:
      - { <<: *tls-file, source: ./zenoh/client-tls.json5, target: /etc/cotransport/client-tls.json5 }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./tls/certs}/ca.pem", target: /etc/cotransport/tls/ca.pem }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./tls/certs}/${COTRANSPORT_TLS_NODE:?set COTRANSPORT_TLS_NODE, the name of this host's files (sim-b for sim-b.pem, sim-b.key)}.pem", target: /etc/cotransport/tls/node.pem }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./tls/certs}/${COTRANSPORT_TLS_NODE:?set COTRANSPORT_TLS_NODE}.key", target: /etc/cotransport/tls/node.key }
    deploy:
      mode: replicated
      replicas: ${COTRANSPORT_SIM_REPLICAS:-1}
      resources: { limits: { cpus: "2", memory: 3g } }
    restart: unless-stopped
    stop_grace_period: 10s
    healthcheck:
      test: ["CMD", "python", "-m", "cotransport.apps.entrypoint", "--health"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s
    read_only: true
    tmpfs:
      - /tmp
    cap_drop: [ALL]
    security_opt: [no-new-privileges:true]
    logging:
      driver: json-file
      options: { max-size: 10m, max-file: "3" }
