#!/usr/bin/env bash
# Makes sure a Docker engine and docker-compose answer (make cluster-test, on a fresh machine):
# installs Debian's docker.io, docker-compose and debootstrap when missing, and starts dockerd
# by hand where no init system does (our machines and CI run no systemd). Idempotent.
set -euo pipefail
need=""
command -v dockerd >/dev/null || need="$need docker.io"
command -v docker-compose >/dev/null || need="$need docker-compose"
command -v debootstrap >/dev/null || need="$need debootstrap"
if [ -n "$need" ]; then
  echo "[engine] apt-get install$need"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $need >/dev/null
fi
if ! docker info >/dev/null 2>&1; then
  echo "[engine] starting dockerd (log: /var/log/fusionrl-dockerd.log)"
  nohup dockerd >/var/log/fusionrl-dockerd.log 2>&1 &
  for _ in $(seq 1 60); do
    docker info >/dev/null 2>&1 && break
    sleep 1
  done
fi
docker info >/dev/null 2>&1 || { tail -20 /var/log/fusionrl-dockerd.log >&2; echo "[engine] dockerd did not start" >&2; exit 1; }
echo "[engine] $(docker version -f 'engine {{.Server.Version}}'), $(docker-compose version --short 2>/dev/null | sed 's/^/docker-compose /')"
