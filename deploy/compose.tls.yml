# The central host of a deployment with nodes on other machines: docker-compose.yml's
# router with deploy/zenoh/router-tls.json5 (mutual TLS on 7448, access control by the
# certificate's common name), its TLS port published. The services of docker-compose.yml
# stay on plain TCP inside the compose network. docs/deploy.md has the whole procedure:
#
#   deploy/tls/make-certs.sh router:planner-host.lan,192.168.1.10 pose-worker@worker-b
#   sudo chown 10001 deploy/tls/certs/router.key     # the router runs as uid 10001
#   docker compose -f docker-compose.yml -f deploy/compose.tls.yml up -d
#
# Paths are relative to the project directory (where docker-compose.yml is). A missing
# certificate or key stops `up` with the path (create_host_path: false), instead of an
# empty folder made in its place.
x-tls-file: &tls-file
  type: bind
  read_only: true
  bind: { create_host_path: false }

services:
  router:
    command: ["-c", "/etc/zenoh/router-tls.json5"]
    environment:
      # The same, for the Python router (deploy/compose.python-router.yml); zenohd ignores them.
      COTRANSPORT_ZENOH_CONFIG: /etc/zenoh/router-tls.json5
      COTRANSPORT_ZENOH_LISTEN: tcp/0.0.0.0:7447,tls/0.0.0.0:7448
    volumes:
      - { <<: *tls-file, source: ./deploy/zenoh/router-tls.json5, target: /etc/zenoh/router-tls.json5 }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./deploy/tls/certs}/ca.pem", target: /etc/cotransport/tls/ca.pem }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./deploy/tls/certs}/router.pem", target: /etc/cotransport/tls/node.pem }
      - { <<: *tls-file, source: "${COTRANSPORT_TLS_DIR:-./deploy/tls/certs}/router.key", target: /etc/cotransport/tls/node.key }
    ports:
      # Added to docker-compose.yml's plain port (loopback): every other machine comes in
      # here, with a certificate of this CA or not at all.
      - "${COTRANSPORT_ZENOH_TLS_PUBLISH:-0.0.0.0:7448}:7448"
