"""The compose deployment: docker-compose.yml validates, refuses to run without credentials,
has the shape scaling needs; the router configs match fusionrl/app/security/; the entry scripts
do what docker-compose.yml relies on; the scale command line."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import stat
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from fusionrl.app.compose import (
    ComposeError,
    compose_scale_command,
    find_compose,
    run_compose_scale,
    run_swarm_scale,
    swarm_scale_command,
)
from fusionrl.app.security import ROLE_USERS, access_control, password_env, render_router_json5

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "docker-compose.yml"
PASSWORDS = {password_env(role): f"{role}-pw-0123456789" for role in ROLE_USERS}


def _compose_cli() -> list[str]:
    """The compose CLI the project runs (fusionrl.app.compose.find_compose): the Docker plugin
    (`docker compose`, v2) where it answers, else Debian's `docker-compose` (v1.29). Only a
    machine with neither skips (docs/developers.md, "Skips")."""
    try:
        return find_compose()
    except ComposeError as exc:
        pytest.skip(f"no compose CLI: {exc}")


def _compose_config(env: dict[str, str], tmp_path: Path) -> subprocess.CompletedProcess[str]:
    cli = _compose_cli()
    empty = tmp_path / "empty.env"  # a developer's .env must not fill in what the test omits
    empty.write_text("")
    return subprocess.run(
        [*cli, "-f", str(COMPOSE_FILE), "--env-file", str(empty), "config", "-q"],
        env={"PATH": os.environ["PATH"], **env},
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_compose_config_passes_with_credentials(tmp_path: Path) -> None:
    done = _compose_config(PASSWORDS, tmp_path)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("role", ["learner", "actor"])
def test_compose_config_fails_naming_a_missing_credential(tmp_path: Path, role: str) -> None:
    env = {k: v for k, v in PASSWORDS.items() if k != password_env(role)}
    done = _compose_config(env, tmp_path)
    assert done.returncode != 0
    assert password_env(role) in done.stderr


def _services() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE_FILE.read_text())["services"]


def test_compose_shape() -> None:
    services = _services()
    assert {"router", "replay", "learner", "actor", "tensorboard"} <= set(services)
    # the router: our image's secured router (the zenoh runtime of our wheel), as root only to
    # hand its key to the unprivileged user; deploy/compose.zenohd.yml swaps in the official
    # image of the same version
    router = services["router"]
    assert router["image"] == services["replay"]["image"] and router["user"] == "0:0"
    assert router["command"][:3] == ["router", "--listen", "tls/0.0.0.0:7447"]
    zenohd = yaml.safe_load((REPO / "deploy" / "compose.zenohd.yml").read_text())["services"]
    wheel = importlib.metadata.version("eclipse-zenoh")
    assert zenohd["router"]["image"] == f"eclipse/zenoh:{wheel}"
    assert services["learner"]["restart"] == "on-failure"  # its budget's end is final
    assert services["replay"]["restart"] == "unless-stopped"
    actor = services["actor"]
    assert "container_name" not in actor and "ports" not in actor  # --scale actor=40 works
    for name in ("replay", "learner", "actor"):
        svc = services[name]
        env = svc["environment"]
        assert env["FUSION_ZENOH__CONNECT"] == "tls/router:7447"
        assert env["FUSION_ZENOH__USER"] == name
        assert env["FUSION_ZENOH__PASSWORD"].startswith(f"${{{password_env(name)}:?")
        assert svc["depends_on"]["router"]["condition"] == "service_healthy"
        assert "healthcheck" in svc
    assert services["learner"]["depends_on"]["replay"]["condition"] == "service_healthy"
    assert services["tensorboard"]["profiles"] == ["tensorboard"]
    for name in ("replay", "learner", "actor"):  # as tests/integration/test_netns.py
        assert services[name]["sysctls"]["net.ipv4.tcp_retries2"] == 5
    # the router gives a vanished peer up before zenoh's 10 s lease closes the link (closing it
    # with data unsent would block its routing for zenoh's 10 s SO_LINGER; docs/cluster.md)
    assert services["router"]["sysctls"]["net.ipv4.tcp_retries2"] == 3
    volumes = " ".join(
        str(v) for v in services["replay"]["volumes"] + services["learner"]["volumes"]
    )
    assert "replay-snapshots:/data/replay" in volumes and "learner-checkpoints:" in volumes


def test_both_builders_filter_the_context_alike() -> None:
    # BuildKit reads deploy/Dockerfile.dockerignore, the legacy builder the root .dockerignore
    assert (REPO / ".dockerignore").read_text() == (
        REPO / "deploy" / "Dockerfile.dockerignore"
    ).read_text()
    allowed = {
        line[1:].split("/")[0]
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.startswith("!")
    }
    for line in (REPO / "deploy" / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY ") and "--from" not in line:
            for src in line.split()[1:-1]:
                assert src.split("/")[0] in allowed, f"{src} is filtered out of the context"


def test_no_literal_credential_in_the_deployment() -> None:
    texts = [COMPOSE_FILE, *sorted((REPO / "deploy").rglob("*"))]
    for path in texts:
        if path.is_file() and path.suffix in {".yml", ".json5", ".sh", ""}:
            text = path.read_text()
            for value in PASSWORDS.values():
                assert value not in text
    for name, svc in _services().items():
        for key, value in (svc.get("environment") or {}).items():
            if "PASSWORD" in key:  # from the environment: required, or (robot) empty if unset
                text = str(value)
                assert text.startswith("${") and (":?" in text or text.endswith(":-}")), (name, key)


def test_router_configs_are_rendered_from_security_module() -> None:
    secure = REPO / "deploy" / "zenoh" / "router-secure.json5"
    assert secure.read_text() == render_router_json5(), (
        "deploy/zenoh/router-secure.json5 is stale: run "
        "`fusion deploy render-router-config --out-dir deploy/zenoh`"
    )
    conf = zenoh.Config.from_file(str(secure))
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/shared_memory/enabled") == "false"  # TLS on: shm off
    acl = zenoh.Config.from_file(str(REPO / "deploy" / "zenoh" / "acl.json5"))
    assert len(acl.get_json("access_control/rules")) > 2 * len(access_control()["policies"])
    plain = zenoh.Config.from_file(str(REPO / "deploy" / "zenoh" / "router.json5"))
    assert plain.get_json("scouting/multicast/enabled") == "false"


def test_dockerfile_one_image_non_root_no_credentials() -> None:
    text = (REPO / "deploy" / "Dockerfile").read_text()
    assert "python:3.11-slim" in text
    assert "download.pytorch.org/whl/${TORCH_VARIANT}" in text and "ARG TORCH_VARIANT=cpu" in text
    assert "USER fusion" in text
    for line in text.splitlines():
        if line.lstrip().startswith(("ENV", "ARG")):
            assert "PASSWORD" not in line.upper() and "SECRET" not in line.upper(), line


def _run_sh(script: Path, *args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["sh", str(script), *args], env=env, capture_output=True, text=True, timeout=30
    )


def test_router_entrypoint_writes_dictionary_and_refuses_without_password(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    certs.mkdir()
    for name in ("ca.pem", "router.pem", "router-key.pem"):
        (certs / name).write_text("x")
    dictionary = tmp_path / "run" / "usrpwd.txt"
    env = {
        "PATH": os.environ["PATH"],
        "FUSION_CERTS": str(certs),
        "FUSION_USRPWD_FILE": str(dictionary),
        "ZENOHD": "echo",
        **PASSWORDS,
    }
    script = REPO / "deploy" / "zenoh" / "router-entrypoint.sh"
    done = _run_sh(script, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["-c", "/etc/fusion/router-secure.json5"]
    lines = dictionary.read_text().splitlines()
    assert lines == [f"{r}:{PASSWORDS[password_env(r)]}" for r in ROLE_USERS]
    assert stat.S_IMODE(dictionary.stat().st_mode) == 0o600

    del env[password_env("replay")]
    done = _run_sh(script, env=env)
    assert done.returncode == 2 and "FUSIONRL_REPLAY_PASSWORD" in done.stderr


def test_image_entrypoint_gives_each_actor_replica_its_own_id(tmp_path: Path) -> None:
    stub = tmp_path / "fusion"
    stub.write_text('#!/bin/sh\necho "$@"\n')
    stub.chmod(0o755)
    env = {"PATH": f"{tmp_path}{os.pathsep}{os.environ['PATH']}"}
    script = REPO / "deploy" / "entrypoint.sh"
    args = _run_sh(script, "actor", "--envs", "4", env=env).stdout.split()
    host = subprocess.run(["hostname"], capture_output=True, text=True).stdout.strip()
    assert args[:3] == ["actor", "--index", args[2]] and args[2].isdigit()
    assert args[3:] == ["--id", f"actor-{host}", "--envs", "4"]
    args = _run_sh(script, "actor", "--id", "a7", "--index", "7", env=env).stdout.split()
    assert args == ["actor", "--id", "a7", "--index", "7"]
    assert _run_sh(script, "replay", "--run", "r", env=env).stdout.split() == [
        "replay",
        "--run",
        "r",
    ]


def test_compose_scale_command() -> None:
    # no -f: compose's own rules (COMPOSE_FILE, else the file and its override) pick the files
    assert compose_scale_command(40) == [
        "docker",
        "compose",
        "up",
        "-d",
        "--scale",
        "actor=40",
        "--no-recreate",
    ]
    cmd = compose_scale_command(0, files=["x.yml", "y.yml"], compose=["docker-compose"])
    assert cmd[:5] == ["docker-compose", "-f", "x.yml", "-f", "y.yml"] and "actor=0" in cmd
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="integer >= 0"):
            compose_scale_command(bad)  # type: ignore[arg-type]


def test_scale_actors_runs_compose_and_reports_failure() -> None:
    calls: list[list[str]] = []

    def ok(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        calls.append(args)
        return subprocess.CompletedProcess(args, 0, "", "")

    def broken(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(args, 1, "", "no such service: actor")

    run_compose_scale(3, compose=["docker", "compose"], runner=ok)
    assert calls == [compose_scale_command(3)]
    with pytest.raises(ComposeError, match="no such service"):
        run_compose_scale(3, compose=["docker", "compose"], runner=broken)


def test_swarm_scale_command() -> None:
    # `fusion scale actors N --swarm STACK`: the actor service of the stack deploy/stack.yml made
    assert swarm_scale_command(12, "fusion") == ["docker", "service", "scale", "fusion_actor=12"]
    assert swarm_scale_command(0, "ci", detach=True) == [
        "docker",
        "service",
        "scale",
        "--detach",
        "ci_actor=0",
    ]
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="integer >= 0"):
            swarm_scale_command(bad, "fusion")  # type: ignore[arg-type]
    for stack in ("", "a b", "x=1", "a/b"):
        with pytest.raises(ValueError, match="not a stack name"):
            swarm_scale_command(1, stack)


def test_swarm_scale_honours_docker_host_and_reports_a_missing_docker(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[tuple[list[str], dict[str, Any]]] = []

    def ok(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        seen.append((args, kw))
        return subprocess.CompletedProcess(args, 0, "converged", "")

    monkeypatch.setattr(shutil, "which", lambda name: f"/usr/bin/{name}")
    # the docker CLI inherits this process's environment, DOCKER_HOST included...
    run_swarm_scale(4, "fusion", runner=ok)
    assert seen[-1][0] == swarm_scale_command(4, "fusion") and seen[-1][1]["env"] is None
    # ...or gets the one given
    env = {"PATH": os.environ["PATH"], "DOCKER_HOST": "unix:///run/fusion-swarm/n1.sock"}
    run_swarm_scale(4, "fusion", runner=ok, env=env)
    assert seen[-1][1]["env"]["DOCKER_HOST"] == env["DOCKER_HOST"]

    def refused(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(args, 1, "", "This node is not a swarm manager.")

    with pytest.raises(ComposeError, match="not a swarm manager"):
        run_swarm_scale(4, "fusion", runner=refused)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(ComposeError, match="docker is not installed"):
        run_swarm_scale(4, "fusion", runner=ok)
    assert len(seen) == 2  # nothing ran without docker


def test_fusion_scale_swarm_from_the_command_line(monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from fusionrl.app import compose
    from fusionrl.app.cli import app

    calls: list[tuple[int, str, bool]] = []

    def fake(n: int, stack: str, *, detach: bool = False, **kw: Any) -> None:
        calls.append((n, stack, detach))

    monkeypatch.setattr(compose, "run_swarm_scale", fake)
    done = CliRunner().invoke(app, ["scale", "actors", "12", "--swarm", "fusion"])
    assert done.exit_code == 0, done.output
    assert calls == [(12, "fusion", False)] and "fusion_actor scaled to 12" in done.output
    done = CliRunner().invoke(app, ["scale", "actors", "3", "--swarm", "s", "--no-wait"])
    assert done.exit_code == 0 and calls[-1] == (3, "s", True)
    done = CliRunner().invoke(app, ["scale", "actors", "3", "--swarm", "s", "--compose"])
    assert done.exit_code == 2


def test_find_compose_prefers_the_plugin(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(shutil, "which", lambda name: f"/usr/bin/{name}")

    def plugin(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(args, 0, "Docker Compose version v2", "")

    def no_plugin(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess(args, 1, "", "unknown command")

    assert find_compose(runner=plugin) == ["docker", "compose"]
    assert find_compose(runner=no_plugin) == ["docker-compose"]
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(ComposeError, match="install"):
        find_compose(runner=plugin)


def test_passwords_come_from_env_and_a_missing_one_is_named() -> None:
    from fusionrl.app.security import SecurityError, dictionary_text, passwords_from_env

    assert passwords_from_env(PASSWORDS)["actor"] == "actor-pw-0123456789"
    env = {k: v for k, v in PASSWORDS.items() if "MONITOR" not in k and "REPLAY" not in k}
    with pytest.raises(SecurityError, match="FUSIONRL_REPLAY_PASSWORD, FUSIONRL_MONITOR_PASSWORD"):
        passwords_from_env(env)
    with pytest.raises(SecurityError, match="FUSIONRL_ACTOR_PASSWORD: a password needs"):
        passwords_from_env({**PASSWORDS, password_env("actor"): "has:colon-12345"})
    assert dictionary_text({"actor": "p" * 12}) == f"actor:{'p' * 12}\n"


def test_access_control_is_default_deny_with_one_subject_per_role() -> None:
    acl = access_control(run="r1")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert [s["usernames"] for s in acl["subjects"]] == [[r] for r in ROLE_USERS]
    keys_by_role: dict[str, set[tuple[str, str, str]]] = {}
    rules = {rule["id"]: rule for rule in acl["rules"]}
    for policy in acl["policies"]:
        role = policy["subjects"][0].removesuffix("-subject")
        keys_by_role[role] = {
            (rules[r]["flows"][0], m, k)
            for r in policy["rules"]
            for m in rules[r]["messages"]
            for k in rules[r]["key_exprs"]
        }
    put_weights = ("ingress", "put", "fusion/r1/weights")
    answer_sample = ("ingress", "declare_queryable", "fusion/r1/replay/sample")
    assert [r for r, k in keys_by_role.items() if put_weights in k] == ["learner"]
    assert [r for r, k in keys_by_role.items() if answer_sample in k] == ["replay"]
    assert not any(k[1] == "put" and k[0] == "ingress" for k in keys_by_role["monitor"])


def test_dev_certificates_chain_to_the_ca(tmp_path: Path) -> None:
    from cryptography import x509

    from fusionrl.app.security import SecurityError, make_dev_certificates

    paths = make_dev_certificates(tmp_path, hosts=["10.77.0.1", "gpu-box"])
    ca = x509.load_pem_x509_certificate(paths["ca"].read_bytes())
    router = x509.load_pem_x509_certificate(paths["router"].read_bytes())
    router.verify_directly_issued_by(ca)
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"router", "localhost", "gpu-box"} <= set(sans.get_values_for_type(x509.DNSName))
    assert "10.77.0.1" in {str(ip) for ip in sans.get_values_for_type(x509.IPAddress)}
    assert stat.S_IMODE(paths["router-key"].stat().st_mode) == 0o600
    with pytest.raises(SecurityError, match="--force"):
        make_dev_certificates(tmp_path)
