#!/usr/bin/env bash
# Builds the fusionrl image where no image registry and no PyTorch index can be reached (our
# own machines and CI; docs/cluster.md, "Build the image"). With internet access plain
# `docker compose build` is enough.
#
#   deploy/build-image.sh [IMAGE]        default: $FUSION_IMAGE or fusionrl:cpu
#
# 1. The base: FUSION_BASE_IMAGE (default fusionrl-base:bookworm). When that tag is missing and
#    its name starts with fusionrl-base, it is made with `debootstrap --variant=minbase
#    bookworm` (python3.11 and its venv module) and `docker import`; kept for later builds.
# 2. The wheels: the host's pip downloads torch and every dependency into
#    deploy/offline/wheels (kept; a later run downloads only what changed).
# 3. `docker build` with OFFLINE=1: the build installs from those wheels only.
# Each step prints its wall time.
set -euo pipefail
cd "$(dirname "$0")/.."

image="${1:-${FUSION_IMAGE:-fusionrl:cpu}}"
base="${FUSION_BASE_IMAGE:-fusionrl-base:bookworm}"
suite="${FUSION_BASE_SUITE:-bookworm}"
wheels=deploy/offline/wheels
python="${PYTHON:-python3}"
[ -x .venv/bin/python ] && python=.venv/bin/python

step() { printf '[build-image] %s\n' "$*"; }
since() { echo $(( $(date +%s) - $1 )); }

t0=$(date +%s)
if docker image inspect "$base" >/dev/null 2>&1; then
  step "base $base: cached"
elif [[ "$base" == fusionrl-base* ]]; then
  command -v debootstrap >/dev/null || { apt-get update -qq && apt-get install -y -qq debootstrap >/dev/null; }
  root=$(mktemp -d /tmp/fusionrl-base.XXXXXX)
  trap 'rm -rf "$root"' EXIT
  step "base $base: debootstrap $suite (minbase, python3, venv, ca-certificates)..."
  debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates,passwd \
    "$suite" "$root" >/tmp/fusionrl-debootstrap.log 2>&1 \
    || { tail -20 /tmp/fusionrl-debootstrap.log >&2; exit 1; }
  apt-get clean >/dev/null 2>&1 || true
  rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
  tar -C "$root" -c . | docker import -c 'ENV LANG=C.UTF-8' - "$base" >/dev/null
  rm -rf "$root"; trap - EXIT
  step "base $base: made in $(since "$t0") s"
else
  step "base $base: not present; pulling it"
  docker pull "$base"
fi

t1=$(date +%s)
mkdir -p "$wheels"
req=$(mktemp); trap 'rm -f "$req"' EXIT
"$python" - >"$req" <<'PY'
import tomllib
doc = tomllib.load(open("pyproject.toml", "rb"))
print("\n".join(doc["project"]["dependencies"] + doc["build-system"]["requires"]))
PY
stamp="$wheels/.requirements"
if [ -f "$stamp" ] && cmp -s "$req" "$stamp"; then
  step "wheels: cached ($(ls "$wheels" | grep -c '\.whl$') in $wheels)"
else
  step "wheels: downloading into $wheels..."
  # (pip's notes on index folders that hold no such package are dropped, nothing else)
  "$python" -m pip download --quiet --only-binary=:all: --dest "$wheels" -r "$req" \
    2> >(grep -v 'is ignored: it is neither a file nor a directory' >&2)
  cp "$req" "$stamp"
  step "wheels: $(ls "$wheels" | grep -c '\.whl$') wheels, $(du -sh "$wheels" | cut -f1), in $(since "$t1") s"
fi

t2=$(date +%s)
step "image $image: docker build (base $base, offline wheels)..."
DOCKER_BUILDKIT=0 docker build --quiet -f deploy/Dockerfile \
  --build-arg BASE_IMAGE="$base" --build-arg OFFLINE=1 -t "$image" . >/dev/null
size=$(docker image inspect -f '{{.Size}}' "$image")
step "image $image: built in $(since "$t2") s, $(( size / 1000000 )) MB; total $(since "$t0") s"
