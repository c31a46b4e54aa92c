# fusionrl on a Docker Swarm: the stack of docker-compose.yml, spread over several machines
# (docs/cluster.md, "Many machines"). Checked against compose by tests/unit/test_stack.py and
# deployed on a swarm of three emulated machines by `make swarm-test` (tests/swarm).
#
#   docker swarm init                                          # on the first machine
#   docker node update --label-add fusion.role=core NODE       # the router, replay, learner
#   docker node update --label-add fusion.actors=true NODE     # every machine that runs actors
#   fusion certs deploy/certs --host ROUTER-HOST               # file-based secrets, read below
#   printf %s "$FUSIONRL_ACTOR_PASSWORD" | docker secret create fusionrl_actor_password -
#                                                              # ... one per role (docs)
#   docker stack deploy -c deploy/stack.yml fusion
#   fusion scale actors 40 --swarm fusion                      # docker service scale fusion_actor=40
#
# What differs from docker-compose.yml, and why (tests/unit/test_stack.py checks the rest is
# the same: services, image, commands, healthchecks, FUSION_* settings):
# - Swarm ignores `build:` and `restart:`: the image must exist on every node (a registry, or
#   `docker save | ssh NODE docker load`), and restarts are `deploy.restart_policy`.
# - No `profiles`: monitor and tensorboard are there with 0 replicas (`docker service scale`).
#   The robot profile is not: its parts stand for machines of their own (docs/robot.md).
# - `depends_on` is a list, and Swarm ignores it: the roles start together, and one that
#   finds no router within FUSION_ZENOH__OPEN_TIMEOUT_S exits and is restarted.
# - The kernel has no IPVS: every service resolves by DNS round robin (`endpoint_mode:
#   dnsrr`), and ports are published in host mode, on the node the task runs on, on all of
#   its interfaces (Swarm cannot bind one address, as compose's 127.0.0.1).
# - Credentials are Swarm secrets, files under /run/secrets, never environment values:
#   FUSION_ZENOH__PASSWORD_FILE in place of FUSION_ZENOH__PASSWORD, and for the router
#   FUSIONRL_<ROLE>_PASSWORD_FILE in place of FUSIONRL_<ROLE>_PASSWORD (zenoh.password_file and
#   `fusion deploy router` read the file's first line).
# - The router's certificate and key are secrets; the clients get the CA as a config at
#   /certs/ca.pem, the path compose mounts it at.
# - The overlay network is not encrypted: zenoh's TLS covers all traffic to the router.
version: "3.9"

x-role: &role
  image: ${FUSION_IMAGE:-fusionrl:cpu}
  init: true
  stop_grace_period: 30s
  sysctls: &tcp-sysctls
    # as in docker-compose.yml: a vanished peer is dropped after ~13 s, not ~15 min
    net.ipv4.tcp_retries2: 5

x-zenoh-env: &zenoh-env
  FUSION_PRESET: ${FUSION_PRESET:-local}
  FUSION_ZENOH__RUN: ${FUSION_RUN:-default}
  FUSION_ZENOH__CONNECT: tls/router:7447
  FUSION_ZENOH__MODE: client
  FUSION_ZENOH__TLS_ROOT_CA: /certs/ca.pem
  FUSION_ZENOH__OPEN_TIMEOUT_S: "30"

x-ca: &ca
  source: fusion_ca
  target: /certs/ca.pem
  mode: 0444

x-restart-any: &restart-any
  condition: any
  delay: 5s

x-core: &core
  # The router, the replay and the learner: on the node labelled fusion.role=core. The replay's
  # and the learner's volumes are local volumes of that node, so label one node only.
  constraints:
    - node.labels.fusion.role == core

services:
  router:
    image: ${FUSION_IMAGE:-fusionrl:cpu}
    init: true
    sysctls:
      # as in docker-compose.yml: the router gives a vanished peer up in ~3 s, before its lease
      net.ipv4.tcp_retries2: 3
    user: "0:0"
    command: ["router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      # deploy/entrypoint.sh reads the certificate and key from FUSION_CERTS (default /certs)
      FUSION_CERTS: /run/secrets
      FUSIONRL_ACTOR_PASSWORD_FILE: /run/secrets/fusionrl_actor_password
      FUSIONRL_LEARNER_PASSWORD_FILE: /run/secrets/fusionrl_learner_password
      FUSIONRL_REPLAY_PASSWORD_FILE: /run/secrets/fusionrl_replay_password
      FUSIONRL_MONITOR_PASSWORD_FILE: /run/secrets/fusionrl_monitor_password
      FUSIONRL_SUPERVISOR_PASSWORD_FILE: /run/secrets/fusionrl_supervisor_password
      FUSIONRL_OPERATOR_PASSWORD_FILE: /run/secrets/fusionrl_operator_password
    secrets:
      - fusionrl_actor_password
      - fusionrl_learner_password
      - fusionrl_replay_password
      - fusionrl_monitor_password
      - fusionrl_supervisor_password
      - fusionrl_operator_password
      - source: fusion_ca
        target: ca.pem
      - source: fusion_router_cert
        target: router.pem
      - source: fusion_router_key
        target: router-key.pem
        uid: "0"
        gid: "0"
        mode: 0400
    volumes:
      - type: tmpfs
        target: /run/fusion
    ports:
      # actors outside the swarm and the operator's `fusion monitor` / `fusion scale` connect
      # here; inside it every role reaches tls/router:7447 over the overlay network
      - target: 7447
        published: ${FUSION_ROUTER_PORT:-7447}
        protocol: tcp
        mode: host
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2)"]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement: *core
      restart_policy: *restart-any

  replay:
    <<: *role
    command: ["replay"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: replay
      FUSION_ZENOH__PASSWORD_FILE: /run/secrets/fusionrl_replay_password
      FUSION_REPLAY__SNAPSHOT_DIR: /data/replay
    secrets:
      - fusionrl_replay_password
    configs:
      - *ca
    volumes:
      - replay-snapshots:/data/replay
    depends_on:
      - router
    healthcheck:
      test: ["CMD", "fusion-entrypoint", "healthcheck", "replay"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 30s
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement: *core
      restart_policy: *restart-any

  learner:
    <<: *role
    command: ["learner"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: learner
      FUSION_ZENOH__PASSWORD_FILE: /run/secrets/fusionrl_learner_password
      FUSION_LEARNER__CHECKPOINT_DIR: /data/checkpoints
      FUSION_LEARNER__TENSORBOARD_DIR: /data/tensorboard
    secrets:
      - fusionrl_learner_password
    configs:
      - *ca
    volumes:
      - learner-checkpoints:/data/checkpoints
      - tensorboard-logs:/data/tensorboard
    depends_on:
      - router
      - replay
    healthcheck:
      test: ["CMD", "fusion-entrypoint", "healthcheck", "learner"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 60s
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement: *core
      # It exits 0 once its budget (FUSION_LEARNER__TOTAL_UPDATES) is trained and stays down;
      # a crash brings it back, resuming from its newest checkpoint.
      restart_policy:
        condition: on-failure
        delay: 5s

  actor:
    <<: *role
    # A stable id per replica: deploy/entrypoint.sh gives an actor the id actor-<hostname> and
    # a seed from its hostname, and the hostname is the task's slot (1..N), which a restarted or
    # rescheduled task keeps: replica 3 is actor-actor-3 with the same seed wherever it runs.
    hostname: "actor-{{.Task.Slot}}"
    command: ["actor"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: actor
      FUSION_ZENOH__PASSWORD_FILE: /run/secrets/fusionrl_actor_password
    secrets:
      - fusionrl_actor_password
    configs:
      - *ca
    depends_on:
      - router
      - replay
      - learner
    healthcheck:
      # Generous: 12 replicas starting at once on two cores take minutes to import torch,
      # and an unhealthy replica is restarted (swarm) and starts over.
      test: ["CMD-SHELL", "fusion-entrypoint healthcheck actor \"actor-$$(hostname)\""]
      interval: 30s
      timeout: 20s
      retries: 5
      start_period: 180s
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      placement:
        constraints:
          - node.labels.fusion.actors == true
        preferences:
          # over the values of fusion.zone (racks, rooms; nodes without it are one zone), and
          # within a zone over the nodes, Swarm's default
          - spread: node.labels.fusion.zone
      restart_policy: *restart-any

  monitor:
    # `docker service update --replicas 1 --args "monitor --once --json" fusion_monitor`,
    # then `docker service logs fusion_monitor`
    <<: *role
    command: ["monitor"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: monitor
      FUSION_ZENOH__PASSWORD_FILE: /run/secrets/fusionrl_monitor_password
    secrets:
      - fusionrl_monitor_password
    configs:
      - *ca
    depends_on:
      - router
    deploy:
      endpoint_mode: dnsrr
      replicas: 0
      # compose's `restart: "no"`: a one-off
      restart_policy:
        condition: none

  tensorboard:
    # `docker service scale fusion_tensorboard=1`: reads the learner's logs, so it runs on the
    # learner's node; port 6006 (FUSION_TENSORBOARD_PORT) of that node, on all its interfaces,
    # not loopback only as under compose: firewall it
    <<: *role
    entrypoint: ["tensorboard"]
    command: ["--logdir", "/data/tensorboard", "--host", "0.0.0.0", "--port", "6006"]
    volumes:
      - tensorboard-logs:/data/tensorboard:ro
    ports:
      - target: 6006
        published: ${FUSION_TENSORBOARD_PORT:-6006}
        protocol: tcp
        mode: host
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:6006/', timeout=3)"]
      interval: 15s
      timeout: 5s
      retries: 5
      start_period: 20s
    deploy:
      endpoint_mode: dnsrr
      replicas: 0
      placement: *core
      restart_policy: *restart-any

networks:
  default:
    driver: overlay
    # `docker run --network fusion_default` may join it (a one-off role, a debugging shell)
    attachable: true

volumes:
  replay-snapshots:
  learner-checkpoints:
  tensorboard-logs:

configs:
  fusion_ca:
    file: ./certs/ca.pem

secrets:
  # `fusion certs deploy/certs` writes these files; `docker stack deploy` reads them
  fusion_ca:
    file: ./certs/ca.pem
  fusion_router_cert:
    file: ./certs/router.pem
  fusion_router_key:
    file: ./certs/router-key.pem
  # created once by hand, from `fusion deploy secrets` (docs/cluster.md, "Many machines")
  fusionrl_actor_password:
    external: true
  fusionrl_learner_password:
    external: true
  fusionrl_replay_password:
    external: true
  fusionrl_monitor_password:
    external: true
  fusionrl_supervisor_password:
    external: true
  fusionrl_operator_password:
    external: true
