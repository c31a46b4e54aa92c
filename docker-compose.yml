# fusionrl as a cluster: a zenoh router, the replay, the learner and N actors (docs/cluster.md).
#
#   fusion certs deploy/certs              # a development CA and the router's certificate
#   fusion deploy secrets --env-file .env  # a password per role; compose reads .env
#   docker compose up -d --build           # router, replay, learner, one actor
#   docker compose up -d --scale actor=40 --no-recreate
#   docker compose --profile tensorboard up -d tensorboard   # http://127.0.0.1:6006
#   docker compose down                    # volumes (snapshots, checkpoints, logs) stay
#
# Everything is configured by environment variables. Required, without defaults (compose
# refuses to start and names the variable): FUSIONRL_<ROLE>_PASSWORD for actor, learner,
# replay, monitor, supervisor and operator. Optional: FUSION_RUN (run name, default "default"),
# FUSION_CERTS_DIR (default ./deploy/certs), FUSION_ROUTER_BIND (host address the router's
# port is published on, default 127.0.0.1; 0.0.0.0 lets actors on other machines connect),
# FUSION_ROUTER_PORT (default 7447), FUSION_IMAGE (default fusionrl:cpu). Any role setting
# goes in as FUSION_<SECTION>__<FIELD>, e.g. in a docker-compose.override.yml (see
# deploy/compose.override.example.yml); the defaults live in fusion/config only.
#
# Traffic: every role is a zenoh client of `router` over TLS (tls/router:7447), logs in with
# its role's user and password, and may do only what deploy/zenoh/router-secure.json5 allows
# it (app/security.py). Multicast scouting is off everywhere: roles connect by name.

x-role: &role
  image: ${FUSION_IMAGE:-fusionrl:cpu}
  build:
    context: .
    dockerfile: deploy/Dockerfile
    args:
      TORCH_VARIANT: cpu
  init: true
  restart: unless-stopped
  stop_grace_period: 30s
  sysctls: &tcp-sysctls
    # A peer that vanished (a host powered off, a cable pulled) with data in flight is dropped
    # after ~13 s of TCP retransmissions instead of ~15 min: zenoh's lease alone does not close
    # a link whose socket write is stuck (tests/integration/test_netns.py measured it).
    net.ipv4.tcp_retries2: 5

x-zenoh-env: &zenoh-env
  FUSION_ZENOH__RUN: ${FUSION_RUN:-default}
  FUSION_ZENOH__CONNECT: tls/router:7447
  FUSION_ZENOH__MODE: client
  FUSION_ZENOH__TLS_ROOT_CA: /certs/ca.pem
  FUSION_ZENOH__OPEN_TIMEOUT_S: "30"

x-certs: &certs
  type: bind
  source: ${FUSION_CERTS_DIR:-./deploy/certs}
  target: /certs
  read_only: true

services:
  router:
    # The official router, pinned to the version of our Python wheel (eclipse-zenoh==1.10.2).
    image: eclipse/zenoh:1.10.2
    entrypoint: ["/bin/sh", "/etc/fusion/router-entrypoint.sh"]
    environment:
      FUSIONRL_ACTOR_PASSWORD: "${FUSIONRL_ACTOR_PASSWORD:?set FUSIONRL_ACTOR_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_LEARNER_PASSWORD: "${FUSIONRL_LEARNER_PASSWORD:?set FUSIONRL_LEARNER_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_REPLAY_PASSWORD: "${FUSIONRL_REPLAY_PASSWORD:?set FUSIONRL_REPLAY_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_MONITOR_PASSWORD: "${FUSIONRL_MONITOR_PASSWORD:?set FUSIONRL_MONITOR_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_SUPERVISOR_PASSWORD: "${FUSIONRL_SUPERVISOR_PASSWORD:?set FUSIONRL_SUPERVISOR_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_OPERATOR_PASSWORD: "${FUSIONRL_OPERATOR_PASSWORD:?set FUSIONRL_OPERATOR_PASSWORD (fusion deploy secrets writes .env)}"
      RUST_LOG: ${FUSION_ROUTER_LOG:-info}
    volumes:
      - type: bind
        source: ./deploy/zenoh
        target: /etc/fusion
        read_only: true
      - *certs
    tmpfs:
      - /run/fusion
    sysctls: *tcp-sysctls
    ports:
      - "${FUSION_ROUTER_BIND:-127.0.0.1}:${FUSION_ROUTER_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s
    init: true
    restart: unless-stopped

  replay:
    <<: *role
    command: ["replay"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: replay
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_REPLAY_PASSWORD:?set FUSIONRL_REPLAY_PASSWORD (fusion deploy secrets writes .env)}"
      FUSION_REPLAY__SNAPSHOT_DIR: /data/replay
    volumes:
      - replay-snapshots:/data/replay
      - *certs
    depends_on:
      router:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "fusion-entrypoint", "healthcheck", "replay"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 30s

  learner:
    <<: *role
    command: ["learner"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: learner
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_LEARNER_PASSWORD:?set FUSIONRL_LEARNER_PASSWORD (fusion deploy secrets writes .env)}"
      FUSION_LEARNER__CHECKPOINT_DIR: /data/checkpoints
      FUSION_LEARNER__TENSORBOARD_DIR: /data/tensorboard
    volumes:
      - learner-checkpoints:/data/checkpoints
      - tensorboard-logs:/data/tensorboard
      - *certs
    depends_on:
      router:
        condition: service_healthy
      replay:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "fusion-entrypoint", "healthcheck", "learner"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 60s

  actor:
    # Scalable: no container_name and no host port, so `--scale actor=N` runs N replicas; each
    # takes its container hostname as its id (deploy/entrypoint.sh).
    <<: *role
    command: ["actor"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: actor
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_ACTOR_PASSWORD:?set FUSIONRL_ACTOR_PASSWORD (fusion deploy secrets writes .env)}"
    volumes:
      - *certs
    depends_on:
      router:
        condition: service_healthy
      replay:
        condition: service_healthy
      learner:
        condition: service_started
    healthcheck:
      test: ["CMD-SHELL", "fusion-entrypoint healthcheck actor \"actor-$$(hostname)\""]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 60s

  monitor:
    # `docker compose --profile monitor run --rm monitor monitor --once --json`
    <<: *role
    profiles: ["monitor"]
    restart: "no"
    command: ["monitor"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: monitor
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_MONITOR_PASSWORD:?set FUSIONRL_MONITOR_PASSWORD (fusion deploy secrets writes .env)}"
    volumes:
      - *certs
    depends_on:
      router:
        condition: service_healthy

  tensorboard:
    # Reads the learner's logs; published on the host's loopback only.
    <<: *role
    profiles: ["tensorboard"]
    entrypoint: ["tensorboard"]
    command: ["--logdir", "/data/tensorboard", "--host", "0.0.0.0", "--port", "6006"]
    volumes:
      - tensorboard-logs:/data/tensorboard:ro
    ports:
      - "127.0.0.1:${FUSION_TENSORBOARD_PORT:-6006}:6006"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:6006/', timeout=3)"]
      interval: 15s
      timeout: 5s
      retries: 5
      start_period: 20s

  # The robot side (docs/robot.md), `docker compose --profile robot up`: the plant, the three
  # sensor nodes and the policy node, each its own container as each would be its own host
  # (the plant is the base driver, the corner nodes the Raspberry Pis, the policy the Jetson),
  # on a router of their own: the robot's network, plain TCP (deploy/zenoh/router.json5; the
  # robot users of the secured router live in `fusion deploy router --robot`, which compose's
  # zenohd router does not run: docs/robot.md, "Under the secured router"). Link models per
  # corner with FUSION_ROBOT_CORNER1_LOSS / FUSION_ROBOT_CORNER2_LOSS (default 0); the policy is
  # results/${FUSION_ROBOT_WEIGHTS:-acc-dp.safetensors}; the plant's record goes to the
  # robot-runs volume.
  robot-router:
    image: eclipse/zenoh:1.10.2
    profiles: ["robot"]
    command: ["-c", "/etc/fusion/router.json5"]
    volumes:
      - type: bind
        source: ./deploy/zenoh
        target: /etc/fusion
        read_only: true
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 12
    init: true

  robot-sensor-robot: &robot-part
    <<: *role
    profiles: ["robot"]
    command: ["robot", "sensor", "--sensor", "robot", "--connect", "tcp/robot-router:7447"]
    environment:
      FUSION_ZENOH__RUN: ${FUSION_RUN:-default}
      FUSION_ZENOH__OPEN_TIMEOUT_S: "30"
    depends_on:
      robot-router:
        condition: service_healthy

  robot-sensor-corner1:
    <<: *robot-part
    command: ["robot", "sensor", "--sensor", "corner1", "--connect", "tcp/robot-router:7447",
              "--loss", "corner1=${FUSION_ROBOT_CORNER1_LOSS:-0}"]

  robot-sensor-corner2:
    <<: *robot-part
    command: ["robot", "sensor", "--sensor", "corner2", "--connect", "tcp/robot-router:7447",
              "--loss", "corner2=${FUSION_ROBOT_CORNER2_LOSS:-0}"]

  robot-policy:
    <<: *robot-part
    command: ["robot", "policy", "--connect", "tcp/robot-router:7447",
              "--weights", "/weights/${FUSION_ROBOT_WEIGHTS:-acc-dp.safetensors}"]
    volumes:
      - type: bind
        source: ./results
        target: /weights
        read_only: true

  robot-plant:
    <<: *robot-part
    restart: "no"
    command: ["robot", "plant", "--connect", "tcp/robot-router:7447",
              "--out", "/data/runs/robot.json"]
    volumes:
      - robot-runs:/data/runs
    depends_on:
      robot-router:
        condition: service_healthy
      robot-policy:
        condition: service_started

volumes:
  replay-snapshots:
  learner-checkpoints:
  tensorboard-logs:
  robot-runs:
