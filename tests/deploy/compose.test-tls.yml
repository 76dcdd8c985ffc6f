# With deploy/compose.tls.yml: the Python router of compose.test.yml reads the TLS config
# and listens where deploy/zenoh/router-tls.json5 says zenohd does.
services:
  router:
    command: []
    environment:
      COTRANSPORT_ZENOH_CONFIG: /etc/zenoh/router-tls.json5
      COTRANSPORT_ZENOH_LISTEN: tcp/0.0.0.0:7447,tls/0.0.0.0:7448
