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
# deploy/compose.override.example.yml); the defaults live in fusionrl/core/config only.
#
# Traffic: every role is a zenoh client of `router` over TLS (tls/router:7447), logs in with
# its role's user and password, and may do only what deploy/zenoh/router-secure.json5 allows
# it (fusionrl/app/security/). Multicast scouting is off everywhere: roles connect by name.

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
  # One recipe for every role (the replay's sampling ratio and the actors' pacing must agree):
  # the `local` preset of fusionrl/core/config/presets.py unless FUSION_PRESET names another.
  FUSION_PRESET: ${FUSION_PRESET:-local}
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
    # The secured router: TLS, a password per role, access control per role (fusionrl/app/security/),
    # run by our own image (`fusion deploy router`, the zenoh runtime of eclipse-zenoh==1.10.2).
    # It starts as root only to hand the router's private key to the unprivileged user
    # (deploy/entrypoint.sh). `-f deploy/compose.zenohd.yml` runs the official eclipse/zenoh
    # image with the same configuration instead, where Docker Hub is reachable.
    image: ${FUSION_IMAGE:-fusionrl:cpu}
    init: true
    restart: unless-stopped
    sysctls:
      # Shorter than the others' 5: the router holds a link to every peer, and closing a link to
      # a vanished one with data unsent blocks its routing for up to 10 s (zenoh's SO_LINGER)
      # unless TCP gave up first; 3 retries give up in ~3 s, before the 10 s lease
      # (docs/cluster.md, "When a machine or a link fails").
      net.ipv4.tcp_retries2: 3
    user: "0:0"
    command: ["router", "--listen", "tls/0.0.0.0:7447"]
    environment:
      FUSIONRL_ACTOR_PASSWORD: "${FUSIONRL_ACTOR_PASSWORD:?set FUSIONRL_ACTOR_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_LEARNER_PASSWORD: "${FUSIONRL_LEARNER_PASSWORD:?set FUSIONRL_LEARNER_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_REPLAY_PASSWORD: "${FUSIONRL_REPLAY_PASSWORD:?set FUSIONRL_REPLAY_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_MONITOR_PASSWORD: "${FUSIONRL_MONITOR_PASSWORD:?set FUSIONRL_MONITOR_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_SUPERVISOR_PASSWORD: "${FUSIONRL_SUPERVISOR_PASSWORD:?set FUSIONRL_SUPERVISOR_PASSWORD (fusion deploy secrets writes .env)}"
      FUSIONRL_OPERATOR_PASSWORD: "${FUSIONRL_OPERATOR_PASSWORD:?set FUSIONRL_OPERATOR_PASSWORD (fusion deploy secrets writes .env)}"
      # the robot profile's users (fusion deploy secrets --robot), when FUSIONRL_POLICY_PASSWORD is set
      FUSIONRL_POLICY_PASSWORD: "${FUSIONRL_POLICY_PASSWORD:-}"
      FUSIONRL_PLANT_PASSWORD: "${FUSIONRL_PLANT_PASSWORD:-}"
      FUSIONRL_SENSOR_ROBOT_PASSWORD: "${FUSIONRL_SENSOR_ROBOT_PASSWORD:-}"
      FUSIONRL_SENSOR_CORNER1_PASSWORD: "${FUSIONRL_SENSOR_CORNER1_PASSWORD:-}"
      FUSIONRL_SENSOR_CORNER2_PASSWORD: "${FUSIONRL_SENSOR_CORNER2_PASSWORD:-}"
    volumes:
      - *certs
    tmpfs:
      - /run/fusion
    ports:
      - "${FUSION_ROUTER_BIND:-127.0.0.1}:${FUSION_ROUTER_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2)"]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s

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
    # It exits 0 once its budget (FUSION_LEARNER__TOTAL_UPDATES) is trained, leaving the policy
    # and summary.json in learner-checkpoints; a crash (a non-zero exit) brings it back, and it
    # resumes from its newest checkpoint.
    restart: on-failure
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
      # Generous: 12 replicas starting at once on two cores take minutes to import torch,
      # and an unhealthy replica is restarted (swarm) and starts over.
      test: ["CMD-SHELL", "fusion-entrypoint healthcheck actor \"actor-$$(hostname)\""]
      interval: 30s
      timeout: 20s
      retries: 5
      start_period: 180s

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
  # under the secured router: each part logs in as its own user (sensor-<s>, policy, plant),
  # allowed its own robot keys only. Their passwords come from `fusion deploy secrets --robot`;
  # the router accepts the robot users when FUSIONRL_POLICY_PASSWORD is set, and then needs all
  # five. Link models per corner with FUSION_ROBOT_CORNER1_LOSS / FUSION_ROBOT_CORNER2_LOSS
  # (default 0); the policy is results/${FUSION_ROBOT_WEIGHTS:-acc-dp.safetensors}; the
  # plant's record goes to the robot-runs volume.
  robot-sensor-robot: &robot-part
    <<: *role
    profiles: ["robot"]
    command: ["robot", "sensor", "--sensor", "robot"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: sensor-robot
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_SENSOR_ROBOT_PASSWORD:-}"
    volumes:
      - *certs
    depends_on:
      router:
        condition: service_healthy

  robot-sensor-corner1:
    <<: *robot-part
    command: ["robot", "sensor", "--sensor", "corner1",
              "--loss", "corner1=${FUSION_ROBOT_CORNER1_LOSS:-0}"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: sensor-corner1
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_SENSOR_CORNER1_PASSWORD:-}"

  robot-sensor-corner2:
    <<: *robot-part
    command: ["robot", "sensor", "--sensor", "corner2",
              "--loss", "corner2=${FUSION_ROBOT_CORNER2_LOSS:-0}"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: sensor-corner2
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_SENSOR_CORNER2_PASSWORD:-}"

  robot-policy:
    <<: *robot-part
    command: ["robot", "policy", "--weights", "/weights/${FUSION_ROBOT_WEIGHTS:-acc-dp.safetensors}"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: policy
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_POLICY_PASSWORD:-}"
    volumes:
      - *certs
      - type: bind
        source: ./results
        target: /weights
        read_only: true

  robot-plant:
    <<: *robot-part
    restart: "no"
    command: ["robot", "plant", "--out", "/data/runs/robot.json"]
    environment:
      <<: *zenoh-env
      FUSION_ZENOH__USER: plant
      FUSION_ZENOH__PASSWORD: "${FUSIONRL_PLANT_PASSWORD:-}"
    volumes:
      - *certs
      - robot-runs:/data/runs
    depends_on:
      router:
        condition: service_healthy
      robot-policy:
        condition: service_started

volumes:
  replay-snapshots:
  learner-checkpoints:
  tensorboard-logs:
  robot-runs:
