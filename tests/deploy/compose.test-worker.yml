# deploy/compose.worker.yml as tested: the "other machine" is another compose project on
# the central project's network, reaching its router as tls/router:7448.
networks:
  default:
    name: ${COTRANSPORT_TEST_NETWORK:?the central project's network}
    external: true
