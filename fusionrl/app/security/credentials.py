"""Passwords of the secured router's users: never in a file of the repository, each from the
environment, and the router's ``user:password`` dictionary written from them at start.

A role's password comes from ``FUSIONRL_<ROLE>_PASSWORD``, a per-actor user's from
``FUSIONRL_ACTOR_<i>_PASSWORD`` (not ``FUSION_...``: that prefix is the settings' namespace,
``FUSION_<SECTION>__<FIELD>``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from fusionrl.app.security.errors import SecurityError
from fusionrl.app.security.grants import ROLE_USERS, users_for

__all__ = ["dictionary_text", "password_env", "passwords_from_env", "write_dictionary_file"]


def password_env(role: str) -> str:
    """The environment variable that holds a role's (or user's) password:
    ``FUSIONRL_LEARNER_PASSWORD``, ``FUSIONRL_ACTOR_3_PASSWORD`` for the user ``actor-3``."""
    return f"FUSIONRL_{role.upper().replace('-', '_')}_PASSWORD"


_SECRET = re.compile(r"^[^\s:]{12,256}$")


def with_password_files(env: Mapping[str, str]) -> dict[str, str]:
    """``env`` with each ``FUSIONRL_<ROLE>_PASSWORD_FILE`` read into its
    ``FUSIONRL_<ROLE>_PASSWORD`` (the file's first line: a swarm or Kubernetes secret); a
    variable set both ways, or a file that cannot be read, is refused by name."""
    out = dict(env)
    for name, path in env.items():
        if not (name.startswith("FUSIONRL_") and name.endswith("_PASSWORD_FILE")):
            continue
        var = name.removesuffix("_FILE")
        if env.get(var):
            raise SecurityError(f"set {var} or {name}, not both")
        try:
            lines = Path(path).read_text().splitlines()
        except OSError as exc:
            raise SecurityError(f"{name}: cannot read {path}: {exc.strerror}") from None
        out[var] = lines[0].strip() if lines else ""
    return out


def passwords_from_env(
    env: Mapping[str, str] | None = None,
    *,
    roles: Sequence[str] = ROLE_USERS,
    actors: int = 0,
    robot: bool = False,
) -> dict[str, str]:
    """Each user's password from ``FUSIONRL_<ROLE>_PASSWORD``; refuse, naming what is missing.

    The users are :func:`users_for`: with ``actors=N``, ``actor-<i>`` from
    ``FUSIONRL_ACTOR_<i>_PASSWORD``; with ``robot``, also ``FUSIONRL_POLICY_PASSWORD``,
    ``FUSIONRL_PLANT_PASSWORD`` and ``FUSIONRL_SENSOR_<S>_PASSWORD``. No defaults: a default
    password would be everyone's, so a deployment without credentials must not start.
    """
    env = with_password_files(os.environ if env is None else env)
    roles = users_for(actors=actors, roles=roles, robot=robot)
    missing = [password_env(r) for r in roles if not env.get(password_env(r))]
    if missing:
        raise SecurityError(
            f"missing credential: set {', '.join(missing)} "
            "(e.g. `fusion deploy secrets --env-file .env`, then `set -a; . ./.env`)"
        )
    out = {}
    for role in roles:
        value = env[password_env(role)]
        if not _SECRET.match(value):
            raise SecurityError(
                f"{password_env(role)}: a password needs 12-256 characters, no blanks or ':' "
                f"(got {len(value)} characters)"
            )
        out[role] = value
    return out


def dictionary_text(passwords: Mapping[str, str]) -> str:
    """zenoh's usrpwd dictionary: one ``user:password`` line per user."""
    for user in passwords:
        if not re.match(r"^[A-Za-z0-9_.\-]{1,64}$", user):
            raise SecurityError(f"user name {user!r}: use 1-64 characters from A-Z a-z 0-9 _ . -")
    return "".join(f"{user}:{pw}\n" for user, pw in passwords.items())


def write_dictionary_file(path: str | Path, passwords: Mapping[str, str]) -> Path:
    """Write the dictionary readable by this user only (mode 0600)."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(dictionary_text(passwords))
    os.chmod(path, 0o600)
    return path
