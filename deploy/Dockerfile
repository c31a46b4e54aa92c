# syntax=docker/dockerfile:1
# One image for every fusionrl role (router excepted: compose runs the official eclipse/zenoh
# image). Build from the repository root:
#   docker build -f deploy/Dockerfile -t fusionrl:cpu .
#   docker build -f deploy/Dockerfile --build-arg TORCH_VARIANT=cu128 -t fusionrl:cu128 .
# TORCH_VARIANT picks the PyTorch wheel index: cpu (every role) or a CUDA build for the learner
# (deploy/compose.gpu.yml). No credential is baked in: passwords and certificates come from
# the environment and read-only mounts at run time (docker-compose.yml, docs/cluster.md).
ARG PYTHON_IMAGE=python:3.11-slim-bookworm
FROM ${PYTHON_IMAGE}

ARG TORCH_VERSION=2.13.0
ARG TORCH_VARIANT=cpu

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_NUM_THREADS=1

# torch first, from the PyTorch index of the chosen variant: the project pins torch==2.13.0,
# and PyPI's default wheel would pull a multi-GB CUDA build into every CPU role.
RUN pip install --index-url "https://download.pytorch.org/whl/${TORCH_VARIANT}" \
        "torch==${TORCH_VERSION}"

WORKDIR /app
COPY pyproject.toml README.md ./
COPY fusion ./fusion
COPY actors ./actors
COPY models ./models
COPY replay ./replay
COPY learner ./learner
COPY robot ./robot
COPY app ./app
# torch==2.13.0 is already satisfied (a local version such as 2.13.0+cpu matches the pin).
RUN pip install . && python -c "import torch, zenoh, pybullet; print('torch', torch.__version__)"

COPY deploy/entrypoint.sh /usr/local/bin/fusion-entrypoint
RUN chmod 0755 /usr/local/bin/fusion-entrypoint \
    && groupadd --gid 10001 fusion \
    && useradd --uid 10001 --gid fusion --create-home --shell /usr/sbin/nologin fusion \
    && mkdir -p /data/replay /data/checkpoints /data/tensorboard /data/runs \
    && chown -R fusion:fusion /data

# A non-root user; named volumes mounted on /data/* inherit its ownership.
USER fusion
WORKDIR /data
ENTRYPOINT ["/usr/local/bin/fusion-entrypoint"]
CMD ["--help"]
