"""Passwords from files (Docker swarm and Kubernetes secrets): ``zenoh.password_file`` on a
role's side, ``FUSIONRL_<ROLE>_PASSWORD_FILE`` on the router's, each refused by name when
given twice or unreadable, and never echoed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from fusionrl.app.security import SecurityError, passwords_from_env
from fusionrl.app.security.credentials import password_env, with_password_files
from fusionrl.app.security.grants import ROLE_USERS
from fusionrl.core.config import ZenohConfig
from fusionrl.core.session import zenoh_config

SECRET = "s3cret-from-a-file-0123"


def test_a_role_reads_its_password_from_a_file(tmp_path: Path) -> None:
    f = tmp_path / "learner_password"
    f.write_text(SECRET + "\n")
    cfg = ZenohConfig(user="learner", password_file=str(f))
    assert cfg.secret() == SECRET and cfg.password is None
    conf = json.loads(zenoh_config(cfg).get_json("transport/auth/usrpwd"))
    assert (conf["user"], conf["password"]) == ("learner", SECRET)
    assert SECRET not in repr(cfg)


def test_a_password_given_twice_or_a_missing_file_fails_naming_the_field(tmp_path: Path) -> None:
    f = tmp_path / "pw"
    f.write_text(SECRET)
    with pytest.raises(ValidationError) as twice:
        ZenohConfig(user="u", password="inline-0123456789", password_file=str(f))
    assert "password_file" in str(twice.value) and "not both" in str(twice.value)
    assert "inline-0123456789" not in str(twice.value)
    with pytest.raises(ValidationError) as missing:
        ZenohConfig(user="u", password_file=str(tmp_path / "nope"))
    assert "password_file" in str(missing.value) and "not a readable file" in str(missing.value)


def test_the_router_reads_each_roles_password_file(tmp_path: Path) -> None:
    env = {}
    for role in ROLE_USERS:
        f = tmp_path / role
        f.write_text(f"{role}-pw-0123456789\n")
        env[password_env(role) + "_FILE"] = str(f)
    got = passwords_from_env(env)
    assert got == {role: f"{role}-pw-0123456789" for role in ROLE_USERS}


def test_the_router_refuses_a_password_given_twice_or_unreadable(tmp_path: Path) -> None:
    f = tmp_path / "pw"
    f.write_text(SECRET)
    var = password_env("learner")
    with pytest.raises(SecurityError, match=f"set {var} or {var}_FILE, not both"):
        with_password_files({var: SECRET, var + "_FILE": str(f)})
    with pytest.raises(SecurityError, match=f"{var}_FILE: cannot read"):
        with_password_files({var + "_FILE": str(tmp_path / "nope")})
