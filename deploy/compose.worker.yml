# Pose workers on another machine: clients of the central router over mutual TLS
# (deploy/compose.tls.yml there). Each host gets its own key and certificate, common name
# pose-worker (the router's access control lets that name serve candidate batches and
# nothing else):
#
#   deploy/tls/make-certs.sh pose-worker@worker-b           # on the machine with the CA
#   # copy ca.pem, worker-b.pem, worker-b.key to this host's deploy/tls/certs/, then
#   sudo chown 10001 deploy/tls/certs/worker-b.key           # the image's user reads it
#   export COTRANSPORT_ROUTER=tls/planner-host.lan:7448 COTRANSPORT_TLS_NODE=worker-b
#   docker compose -f deploy/compose.worker.yml --parallel 1 build
#   COTRANSPORT_POSE_WORKERS=4 docker compose -f deploy/compose.worker.yml up -d
#
# The router's name (planner-host.lan) must be among its certificate's names. A missing
# certificate or key (a wrong COTRANSPORT_TLS_NODE) stops `up` with its path.
name: cotransport-workers

x-tls-file: &tls-file
  type: bind
  read_only: true
  bind: { create_host_path: false }

services:
  pose_worker:
    build:
      context: ..
      dockerfile: Dockerfile
      target: pose_worker
      args:
        PYTHON_IMAGE: ${COTRANSPORT_PYTHON_IMAGE:-python:3.11-slim-bookworm}
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/pose_worker:${COTRANSPORT_TAG:-latest}
    environment:
      COTRANSPORT_ZENOH_CONNECT: ${COTRANSPORT_ROUTER:?set COTRANSPORT_ROUTER, e.g. tls/planner-host.lan:7448}
      COTRANSPORT_ZENOH_CONFIG: /etc/cotransport/client-tls.json5
    volumes:
      - { <<: *tls-file, source: ./zenoh/client-tls.json5, target: /etc/cotransport/client-tls.json5 }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./tls/certs}/ca.pem", target: /etc/cotransport/tls/ca.pem }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./tls/certs}/${COTRANSPORT_TLS_NODE:?set COTRANSPORT_TLS_NODE, the name of this host's files (worker-b for worker-b.pem, worker-b.key)}.pem", target: /etc/cotransport/tls/node.pem }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./tls/certs}/${COTRANSPORT_TLS_NODE:?set COTRANSPORT_TLS_NODE}.key", target: /etc/cotransport/tls/node.key }
    deploy:
      mode: replicated
      replicas: ${COTRANSPORT_POSE_WORKERS:-2}
      resources: { limits: { cpus: "1", memory: 512m } }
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
