# The official zenoh router instead of our own, where Docker Hub is reachable:
#   docker compose -f docker-compose.yml -f deploy/compose.zenohd.yml up -d
# Same version as our Python wheel (eclipse-zenoh==1.10.2), same secured configuration
# (deploy/zenoh/router-secure.json5, rendered from fusionrl/app/security/), the password list written
# into a tmpfs at start (deploy/zenoh/router-entrypoint.sh). Not run by make cluster-test: the
# image cannot be pulled on our machines (docs/cluster.md).
services:
  router:
    image: eclipse/zenoh:1.10.2
    # `sh -c` drops the base file's command (our router's options, meaningless to zenohd).
    entrypoint: ["/bin/sh", "-c", "exec /bin/sh /etc/fusion/router-entrypoint.sh", "router"]
    environment:
      RUST_LOG: ${FUSION_ROUTER_LOG:-info}
    volumes:
      - type: bind
        source: ./deploy/zenoh
        target: /etc/fusion
        read_only: true
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
