"""docker compose and Docker Swarm from Python: the command lines the cluster CLI runs
(``fusion scale actors N --compose``, ``fusion scale actors N --swarm STACK``).

The functions that build command lines are pure (tested without a Docker engine); the runner
takes the subprocess function as a parameter so a test can stand in for Docker.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "ComposeError",
    "compose_scale_command",
    "find_compose",
    "run_compose",
    "run_compose_scale",
    "run_swarm_scale",
    "swarm_scale_command",
]


# The compose CLI: the Docker plugin (`docker compose`, v2) is the default; Debian's
# `docker-compose` (v1.29) takes the same arguments for everything used here.
_PLUGIN = ("docker", "compose")
_STANDALONE = ("docker-compose",)

Runner = Callable[..., "subprocess.CompletedProcess[str]"]


class ComposeError(RuntimeError):
    """docker compose is missing or failed; the message carries its stderr."""


def compose_scale_command(
    n: int,
    *,
    files: Sequence[str | Path] = (),
    service: str = "actor",
    compose: Sequence[str] = _PLUGIN,
) -> list[str]:
    """``docker compose [-f FILE ...] up -d --scale actor=N --no-recreate``.

    Without ``files`` compose finds its files by its own rules, as `docker compose up` did:
    ``COMPOSE_FILE`` where set, else docker-compose.yml with docker-compose.override.yml
    beside it. A fixed ``-f docker-compose.yml`` would leave the override out, and the new
    replicas would start without its settings.
    ``--no-recreate`` keeps the running containers (the learner's and replay's state, the
    actors already working) and only adds or removes replicas.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"number of {service} replicas must be an integer >= 0, got {n!r}")
    chosen = [arg for f in files for arg in ("-f", str(f))]
    return [*compose, *chosen, "up", "-d", "--scale", f"{service}={n}", "--no-recreate"]


def find_compose(*, runner: Runner = subprocess.run) -> list[str]:
    """The compose CLI available here: ``docker compose`` if the plugin answers, else
    ``docker-compose``; :class:`ComposeError` when there is neither."""
    if shutil.which("docker"):
        probe = runner(
            [*_PLUGIN, "version"], capture_output=True, text=True, timeout=30, check=False
        )
        if probe.returncode == 0:
            return list(_PLUGIN)
    if shutil.which("docker-compose"):
        return list(_STANDALONE)
    raise ComposeError(
        "neither `docker compose` nor `docker-compose` is installed "
        "(https://docs.docker.com/compose/install/)"
    )


def run_compose(
    args: Sequence[str],
    *,
    runner: Runner = subprocess.run,
    timeout_s: float = 900.0,
    **kw: Any,
) -> subprocess.CompletedProcess[str]:
    """Run a compose command line; raise :class:`ComposeError` with its stderr on failure."""
    try:
        done = runner(
            list(args), capture_output=True, text=True, timeout=timeout_s, check=False, **kw
        )
    except FileNotFoundError as exc:
        raise ComposeError(f"{args[0]}: not found ({exc})") from exc
    except subprocess.TimeoutExpired as exc:
        raise ComposeError(f"{' '.join(args)}: no answer within {timeout_s} s") from exc
    if done.returncode != 0:
        raise ComposeError(
            f"{' '.join(args)} failed with exit status {done.returncode}: "
            f"{(done.stderr or '').strip()[-2000:]}"
        )
    return done


def run_compose_scale(
    n: int,
    *,
    files: Sequence[str | Path] = (),
    compose: Sequence[str] | None = None,
    runner: Runner = subprocess.run,
    timeout_s: float = 900.0,
) -> subprocess.CompletedProcess[str]:
    """Scale the compose ``actor`` service to ``n`` replicas, keeping running containers."""
    cli = list(compose) if compose is not None else find_compose(runner=runner)
    return run_compose(
        compose_scale_command(n, files=files, compose=cli), runner=runner, timeout_s=timeout_s
    )


def swarm_scale_command(
    n: int, stack: str, *, service: str = "actor", detach: bool = False
) -> list[str]:
    """``docker service scale [--detach] STACK_actor=N``: the actor service of a stack
    deployed with ``docker stack deploy -c deploy/stack.yml STACK``. The engine is the one
    the docker CLI is pointed at (``DOCKER_HOST``, ``docker context``), a manager of the
    swarm. Without ``detach`` the CLI waits until the service converged (every task running,
    and healthy where it has a healthcheck)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"number of {service} replicas must be an integer >= 0, got {n!r}")
    if not stack or any(c.isspace() or c in "=/" for c in stack):
        raise ValueError(f"not a stack name: {stack!r}")
    return [
        "docker",
        "service",
        "scale",
        *(["--detach"] if detach else []),
        f"{stack}_{service}={n}",
    ]


def run_swarm_scale(
    n: int,
    stack: str,
    *,
    detach: bool = False,
    runner: Runner = subprocess.run,
    timeout_s: float = 900.0,
    env: dict[str, str] | None = None,
) -> subprocess.CompletedProcess[str]:
    """Scale the ``actor`` service of the Swarm stack ``stack`` to ``n`` replicas; the docker
    CLI gets this process's environment (``DOCKER_HOST`` included) unless ``env`` is given.
    :class:`ComposeError` when docker is missing or the command fails."""
    argv = swarm_scale_command(n, stack, detach=detach)
    if shutil.which("docker") is None:
        raise ComposeError("docker is not installed (https://docs.docker.com/engine/install/)")
    return run_compose(argv, runner=runner, timeout_s=timeout_s, env=env)
