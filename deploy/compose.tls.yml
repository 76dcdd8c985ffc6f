# The central host of a deployment with nodes on other machines: docker-compose.yml's
# router with deploy/zenoh/router-tls.json5 (mutual TLS on 7448, access control by the
# certificate's common name), its TLS port published. The services of docker-compose.yml
# stay on plain TCP inside the compose network. docs/deploy.md has the whole procedure:
#
#   deploy/tls/make-certs.sh router:planner-host.lan,192.168.1.10 pose-worker@worker-b
#   docker compose -f docker-compose.yml -f deploy/compose.tls.yml up -d
#
# Paths are relative to the project directory (where docker-compose.yml is).
services:
  router:
    command: ["-c", "/etc/zenoh/router-tls.json5"]
    volumes:
      - ./deploy/zenoh/router-tls.json5:/etc/zenoh/router-tls.json5:ro
      - ${COTRANSPORT_TLS_DIR:-./deploy/tls/certs}/ca.pem:/etc/cotransport/tls/ca.pem:ro
      - ${COTRANSPORT_TLS_DIR:-./deploy/tls/certs}/router.pem:/etc/cotransport/tls/node.pem:ro
      - ${COTRANSPORT_TLS_DIR:-./deploy/tls/certs}/router.key:/etc/cotransport/tls/node.key:ro
    ports:
      # Added to docker-compose.yml's plain port (loopback): every other machine comes in
      # here, with a certificate of this CA or not at all.
      - "${COTRANSPORT_ZENOH_TLS_PUBLISH:-0.0.0.0:7448}:7448"
