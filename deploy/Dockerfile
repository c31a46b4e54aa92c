# syntax=docker/dockerfile:1
# One image for every fusionrl role, the router included (`fusion deploy router`, the same zenoh
# runtime as the roles; deploy/compose.zenohd.yml swaps in the official eclipse/zenoh image).
# Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t fusionrl:cpu .                   # with internet access
#   docker build -f deploy/Dockerfile --build-arg TORCH_VARIANT=cu128 -t fusionrl:cu128 .
#   deploy/build-image.sh                                                 # on a closed network
#
# With internet access the defaults are all you need: a python:3.11-slim base and torch from
# PyTorch's own index (TORCH_VARIANT: cpu for every role, a CUDA build for a GPU learner,
# deploy/compose.gpu.yml). PyPI's default torch wheel would pull a multi-GB CUDA build into every
# CPU role.
#
# On a closed network (no Docker Hub, no PyTorch index; docs/cluster.md, "Build the image"):
#   BASE_IMAGE   any Debian-like image with python3.11 and its venv module, e.g. one made with
#                debootstrap and `docker import` (deploy/build-image.sh does both);
#   deploy/offline/wheels/   wheels copied into the build (deploy/build-image.sh fills it with
#                torch and every dependency); pip looks there first;
#   OFFLINE=1    pip uses those wheels only and never an index;
#   PIP_CA_BUNDLE a CA bundle under deploy/offline/ that pip trusts, for a network whose package
#                index is reached through an inspecting proxy.
# No credential is baked in: passwords and certificates come from the environment and read-only
# mounts at run time (docker-compose.yml, docs/cluster.md).
ARG BASE_IMAGE=python:3.11-slim-bookworm

# The dependency list, read from pyproject.toml. A stage of its own: the build stage copies the
# list, and Docker's cache compares a copied file by its content, so a change elsewhere in
# pyproject.toml (a test marker, a version) reuses the installed dependencies.
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml /src/pyproject.toml
RUN python3 -c 'import tomllib; d = tomllib.load(open("/src/pyproject.toml", "rb")); print("\n".join(d["project"]["dependencies"] + d["build-system"]["requires"]))' > /requirements.txt

# Stage 1 builds the virtual environment; only /opt/fusion goes on, so the wheels copied in for
# a closed network never weigh on the image.
FROM ${BASE_IMAGE} AS build

ARG TORCH_VERSION=2.13.0
ARG TORCH_VARIANT=cpu
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/${TORCH_VARIANT}
ARG OFFLINE=0
ARG PIP_CA_BUNDLE=

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_NUM_THREADS=1 \
    VIRTUAL_ENV=/opt/fusion \
    PATH=/opt/fusion/bin:$PATH

# A virtual environment: Debian's own python3 refuses system-wide pip installs (PEP 668), and
# the same path works on python:3.11-slim.
COPY deploy/offline /offline
RUN python3 -m venv /opt/fusion \
    && printf '%s\n' '#!/bin/sh' 'set -eu' \
        'args=""' \
        'if ls /offline/wheels/*.whl >/dev/null 2>&1; then args="--find-links /offline/wheels"; fi' \
        'if [ "${OFFLINE}" = 1 ]; then args="$args --no-index"; fi' \
        'if [ -n "${PIP_CA_BUNDLE}" ]; then args="$args --cert /offline/${PIP_CA_BUNDLE}"; fi' \
        'exec pip install $args "$@"' > /usr/local/bin/fusion-pip \
    && chmod 0755 /usr/local/bin/fusion-pip

# torch first, in a layer of its own (the largest, and it changes least): from the local wheels
# when they hold it, else from the PyTorch index of the chosen variant.
RUN if [ "${OFFLINE}" = 1 ] || ls /offline/wheels/torch-*.whl >/dev/null 2>&1; then \
        fusion-pip "torch==${TORCH_VERSION}"; \
    else \
        fusion-pip --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"; \
    fi

# Then the other dependencies, so that a change of the code alone reuses this layer too (warm
# builds, docs/cluster.md).
COPY --from=requirements /requirements.txt /tmp/requirements.txt
RUN fusion-pip -r /tmp/requirements.txt

# Stage 2, the image: the base, the environment (a layer that changes only with the
# dependencies), then the package itself (the only layer a change of the code rebuilds).
FROM ${BASE_IMAGE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    VIRTUAL_ENV=/opt/fusion \
    PATH=/opt/fusion/bin:$PATH
COPY --from=build /opt/fusion /opt/fusion
COPY deploy/entrypoint.sh /usr/local/bin/fusion-entrypoint
RUN chmod 0755 /usr/local/bin/fusion-entrypoint \
    && groupadd --gid 10001 fusion \
    && useradd --uid 10001 --gid fusion --create-home --shell /usr/sbin/nologin fusion \
    && mkdir -p /data/replay /data/checkpoints /data/tensorboard /data/runs \
    && chown -R fusion:fusion /data

WORKDIR /app
COPY pyproject.toml README.md ./
COPY fusionrl ./fusionrl
# Dependencies are in place (torch==2.13.0 is satisfied by 2.13.0+cpu): the package alone, no
# index needed.
RUN pip install --no-cache-dir --no-deps --no-build-isolation --no-index . \
    && rm -rf build ./*.egg-info \
    && cd / && python -c "import torch, zenoh, pybullet, fusionrl.app.cli; print('torch', torch.__version__)"

# A non-root user; named volumes mounted on /data/* inherit its ownership.
USER fusion
WORKDIR /data
ENTRYPOINT ["/usr/local/bin/fusion-entrypoint"]
CMD ["--help"]
