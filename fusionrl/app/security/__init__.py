"""The secured router: user/password per role, TLS, and access control per role.

One idea per module:

* :mod:`fusionrl.app.security.grants`: who may do what, one table, :data:`ROLE_GRANTS`, turned into
  zenoh's ``access_control`` section (rules, subjects by user name, policies, default deny) by
  :func:`access_control`, and which users a router holds (:func:`users_for`);
* :mod:`fusionrl.app.security.credentials`: each user's password from the environment and the
router's
  ``user:password`` dictionary;
* :mod:`fusionrl.app.security.router_config`: the keys a secured router sets (``fusion deploy
router``,
  the Python router) and ``deploy/zenoh/router-secure.json5`` for the official ``zenohd`` image,
  both from the same :func:`access_control`, so the file that compose runs is the file the
  tests exercise (tests/unit/test_compose.py checks they agree);
* :mod:`fusionrl.app.security.certificates`: a development CA and its router and client
certificates.

The names below are importable from ``fusionrl.app.security`` itself.

Passwords never live in a file of the repository: each comes from the environment
(:mod:`fusionrl.app.security.credentials`).
"""

from __future__ import annotations

from fusionrl.app.security.certificates import make_dev_certificates
from fusionrl.app.security.credentials import (
    dictionary_text,
    password_env,
    passwords_from_env,
    write_dictionary_file,
)
from fusionrl.app.security.errors import SecurityError
from fusionrl.app.security.grants import (
    ROBOT_USERS,
    ROLE_GRANTS,
    ROLE_USERS,
    Grant,
    access_control,
    actor_grants,
    actor_user,
    ros_grants,
    sensor_grants,
    sensor_user,
    users_for,
)
from fusionrl.app.security.router_config import (
    TlsFiles,
    dump_json5,
    render_router_json5,
    router_overlay,
)

__all__ = [
    "ROBOT_USERS",
    "ROLE_GRANTS",
    "ROLE_USERS",
    "Grant",
    "SecurityError",
    "TlsFiles",
    "access_control",
    "actor_grants",
    "actor_user",
    "dictionary_text",
    "dump_json5",
    "make_dev_certificates",
    "password_env",
    "passwords_from_env",
    "render_router_json5",
    "ros_grants",
    "router_overlay",
    "sensor_grants",
    "sensor_user",
    "users_for",
    "write_dictionary_file",
]
