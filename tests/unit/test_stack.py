"""deploy/stack.yml, the Docker Swarm stack, against docker-compose.yml: the same services,
image, commands, healthchecks and FUSION_* settings, and the rules of a Swarm without IPVS
(docs/cluster.md, "Many machines"). :func:`problems` is the checker; the last tests feed it
broken copies and expect each reported."""

from __future__ import annotations

import copy
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "docker-compose.yml"
STACK_FILE = REPO / "deploy" / "stack.yml"

# Compose services the stack leaves out, each with its reason.
COMPOSE_ONLY_SERVICES: dict[str, str] = {
    name: "the robot profile: its parts stand for machines of their own (docs/robot.md), and "
    "the router accepts their users only when all five robot passwords are set"
    for name in (
        "robot-sensor-robot",
        "robot-sensor-corner1",
        "robot-sensor-corner2",
        "robot-policy",
        "robot-plant",
    )
}
# FUSION_* variables only the stack sets, each with its reason.
SWARM_ONLY_SETTINGS: dict[str, str] = {
    "FUSION_ZENOH__PASSWORD_FILE": "the role's password as a Swarm secret file, in place of "
    "FUSION_ZENOH__PASSWORD (zenoh.password_file: docs/cluster.md, Many machines)",
    "FUSION_CERTS": "deploy/entrypoint.sh's folder of the router's certificate and key: the "
    "secrets under /run/secrets, where compose bind-mounts deploy/certs at /certs",
}
# FUSION_* variables only compose sets, each with its reason.
COMPOSE_ONLY_SETTINGS: dict[str, str] = {
    "FUSION_ZENOH__PASSWORD": "a password value in the environment: the stack hands in a file",
}
# The robot profile's passwords, which the stack's router does not get (COMPOSE_ONLY_SERVICES).
ROBOT_PASSWORDS = frozenset(
    f"FUSIONRL_{user}_PASSWORD"
    for user in ("POLICY", "PLANT", "SENSOR_ROBOT", "SENSOR_CORNER1", "SENSOR_CORNER2")
)
# compose's `restart:` -> Swarm's `deploy.restart_policy.condition` (compose's default is "no")
RESTART = {"always": "any", "unless-stopped": "any", "on-failure": "on-failure", "no": "none"}
# keys of a service that are the same in both files
COMPARED = (
    "image",
    "command",
    "entrypoint",
    "user",
    "healthcheck",
    "sysctls",
    "init",
    "stop_grace_period",
)
ACTOR_HOSTNAME = "actor-{{.Task.Slot}}"
SECRETS_DIR = "/run/secrets/"


def load(path: Path) -> dict[str, Any]:
    return yaml.safe_load(path.read_text())


def _fusion_env(svc: dict[str, Any]) -> dict[str, str]:
    env = svc.get("environment") or {}
    assert isinstance(env, dict), "environment as a mapping"
    return {k: str(v) for k, v in env.items() if k.startswith("FUSION_")}


def _secret_targets(svc: dict[str, Any]) -> dict[str, str]:
    """A service's secrets and configs as {path in the container: source}."""
    out = {}
    for kind, base in (("secrets", SECRETS_DIR), ("configs", "/")):
        for ref in svc.get(kind) or []:
            ref = {"source": ref} if isinstance(ref, str) else ref
            target = ref.get("target", ref["source"])
            out[target if target.startswith("/") else base + target] = ref["source"]
    return out


def _named_volumes(svc: dict[str, Any]) -> set[str]:
    """``name:/target[:ro]`` of each named volume (not binds, tmpfs, secrets)."""
    out = set()
    for vol in svc.get("volumes") or []:
        if isinstance(vol, str):
            if not vol.startswith((".", "/", "$")):
                out.add(vol)
        elif vol.get("type") == "volume":
            out.add(f"{vol['source']}:{vol['target']}" + (":ro" if vol.get("read_only") else ""))
    return out


def _ports(svc: dict[str, Any]) -> list[Any]:
    return list(svc.get("ports") or [])


def _compose_target_ports(svc: dict[str, Any]) -> set[int]:
    out = set()
    for port in _ports(svc):
        if isinstance(port, str):
            out.add(int(port.rsplit(":", 1)[-1].split("/")[0]))
        else:
            out.add(int(port["target"]))
    return out


def problems(compose: dict[str, Any], stack: dict[str, Any]) -> list[str]:
    """Every way ``stack`` (deploy/stack.yml) disagrees with ``compose`` (docker-compose.yml) or
    breaks a Swarm rule; empty when it is consistent."""
    bad: list[str] = []
    csvc, ssvc = compose["services"], stack["services"]
    expected = set(csvc) - set(COMPOSE_ONLY_SERVICES)
    for name in sorted(expected - set(ssvc)):
        bad.append(f"{name}: in docker-compose.yml, missing from the stack")
    for name in sorted(set(ssvc) - set(csvc)):
        bad.append(f"{name}: in the stack, not in docker-compose.yml")
    if not str(stack.get("version", "3")).startswith("3"):
        bad.append(f"version {stack.get('version')!r}: docker stack deploy reads 3.x")
    declared_secrets = stack.get("secrets") or {}
    declared_configs = stack.get("configs") or {}

    for name in sorted(expected & set(ssvc)):
        c, s = csvc[name], ssvc[name]
        for key in COMPARED:
            if c.get(key) != s.get(key):
                bad.append(f"{name}: {key} {s.get(key)!r} differs from compose's {c.get(key)!r}")
        # the rules of Swarm
        for key in ("build", "restart", "profiles", "container_name"):
            if key in s:
                bad.append(f"{name}: {key!r} is not for Swarm (ignored or refused)")
        deploy = s.get("deploy") or {}
        if deploy.get("endpoint_mode") != "dnsrr":
            bad.append(
                f"{name}: endpoint_mode {deploy.get('endpoint_mode')!r}, not dnsrr (no IPVS)"
            )
        for port in _ports(s):
            if not isinstance(port, dict) or port.get("mode") != "host":
                bad.append(f"{name}: port {port!r} is not published in host mode (no IPVS)")
        stack_targets = {int(p["target"]) for p in _ports(s) if isinstance(p, dict)}
        if stack_targets != _compose_target_ports(c):
            bad.append(
                f"{name}: ports {sorted(stack_targets)}, compose publishes "
                f"{sorted(_compose_target_ports(c))}"
            )
        depends = s.get("depends_on", [])
        if not isinstance(depends, list):
            bad.append(f"{name}: depends_on must be a list for docker stack deploy")
        elif set(depends) != set(c.get("depends_on") or {}):
            bad.append(f"{name}: depends_on {depends} differs from compose's")
        condition = (deploy.get("restart_policy") or {}).get("condition")
        want = RESTART[str(c.get("restart", "no"))]
        if condition != want:
            bad.append(f"{name}: restart_policy {condition!r}; compose's restart means {want!r}")
        replicas = deploy.get("replicas", 1)
        if bool(c.get("profiles")) != (replicas == 0):
            bad.append(
                f"{name}: {replicas} replicas; a compose profile service starts with 0, "
                "the others with 1 or more"
            )
        if _named_volumes(s) != _named_volumes(c):
            bad.append(
                f"{name}: volumes {sorted(_named_volumes(s))} differ from compose's "
                f"{sorted(_named_volumes(c))}"
            )

        # the settings: FUSION_* alike but for the listed ones
        cenv = {k: v for k, v in _fusion_env(c).items() if k not in COMPOSE_ONLY_SETTINGS}
        senv = {k: v for k, v in _fusion_env(s).items() if k not in SWARM_ONLY_SETTINGS}
        for key in sorted(set(cenv) | set(senv)):
            if cenv.get(key) != senv.get(key):
                bad.append(f"{name}: {key}={senv.get(key)!r}, compose {cenv.get(key)!r}")
        # credentials: a secret file for every password compose passes in, never a value
        mounted = _secret_targets(s)
        senv_all = {k: str(v) for k, v in (s.get("environment") or {}).items()}
        for key, value in senv_all.items():
            if "PASSWORD" in key and not key.endswith("_FILE"):
                bad.append(f"{name}: {key} puts a password into the environment")
            is_file = key.endswith("_FILE") and "PASSWORD" in key
            if is_file and (not value.startswith(SECRETS_DIR) or value not in mounted):
                bad.append(f"{name}: {key}={value} is no secret the service mounts")
        for key in c.get("environment") or {}:
            if "PASSWORD" in key and key not in ROBOT_PASSWORDS and f"{key}_FILE" not in senv_all:
                bad.append(f"{name}: compose's {key} has no {key}_FILE in the stack")
        for target, source in mounted.items():
            pool = declared_secrets if target.startswith(SECRETS_DIR) else declared_configs
            if source not in pool:
                bad.append(f"{name}: {source} is not declared at the top level")
        ca = cenv.get("FUSION_ZENOH__TLS_ROOT_CA")
        if ca and ca not in mounted:
            bad.append(f"{name}: nothing mounted at FUSION_ZENOH__TLS_ROOT_CA={ca}")

    # roles and their places
    def placement(name: str) -> dict[str, Any]:
        return (ssvc.get(name, {}).get("deploy") or {}).get("placement") or {}

    for name in ("router", "replay", "learner"):
        if not any("node.labels." in c for c in placement(name).get("constraints") or []):
            bad.append(f"{name}: not placed by a node label")
    if "tensorboard" in ssvc and placement("tensorboard") != placement("learner"):
        bad.append("tensorboard: not on the learner's node, whose volume it reads")
    if "learner" in ssvc:
        policy = ssvc["learner"].get("deploy", {}).get("restart_policy", {})
        if policy.get("condition") != "on-failure":
            bad.append("learner: restart_policy must be on-failure: its budget's end is final")
    if "actor" in ssvc:
        actor = ssvc["actor"]
        if actor.get("hostname") != ACTOR_HOSTNAME:
            bad.append(f"actor: hostname {actor.get('hostname')!r}, not {ACTOR_HOSTNAME!r}")
        if not any("spread" in p for p in placement("actor").get("preferences") or []):
            bad.append("actor: no spread placement preference")
    for net, spec in (stack.get("networks") or {}).items():
        spec = spec or {}
        if spec.get("driver", "overlay") != "overlay":
            bad.append(f"network {net}: driver {spec.get('driver')!r}, not overlay")
        if "encrypted" in (spec.get("driver_opts") or {}):
            bad.append(f"network {net}: encrypted overlay (zenoh's TLS covers the traffic)")
    for secret, spec in {**declared_secrets, **declared_configs}.items():
        spec = spec or {}
        if spec.get("external") is True:
            continue
        file = spec.get("file")
        if not file or set(spec) - {"file", "name"}:
            bad.append(f"secret {secret}: neither external nor read from a file")
        elif file.startswith("/") or ".." in Path(file).parts:
            bad.append(f"secret {secret}: {file} is not a file beside the stack")
    return bad


def test_the_stack_agrees_with_compose() -> None:
    bad = problems(load(COMPOSE_FILE), load(STACK_FILE))
    assert not bad, "deploy/stack.yml disagrees with docker-compose.yml:\n" + "\n".join(bad)


def test_the_stack_holds_no_credential() -> None:
    text = STACK_FILE.read_text()
    # every assignment to a password variable is a path under /run/secrets
    for match in re.finditer(r"^\s*(\w*PASSWORD\w*)\s*:\s*(\S+)", text, re.MULTILINE):
        key, value = match.groups()
        assert key.endswith("_FILE") and value.startswith(SECRETS_DIR), match.group(0)
    stack = load(STACK_FILE)
    passwords = [s for s in stack["secrets"] if "password" in s]
    assert len(passwords) == 6 and all(stack["secrets"][s] == {"external": True} for s in passwords)
    # the router's certificate and key: the files `fusion certs deploy/certs` writes
    router = _secret_targets(stack["services"]["router"])
    assert stack["services"]["router"]["environment"]["FUSION_CERTS"] == SECRETS_DIR.rstrip("/")
    for name in ("ca.pem", "router.pem", "router-key.pem"):
        source = router[SECRETS_DIR + name]
        assert stack["secrets"][source]["file"] == f"./certs/{name}"
    key = next(
        r
        for r in stack["services"]["router"]["secrets"]
        if isinstance(r, dict) and r["target"] == "router-key.pem"
    )
    assert key["mode"] == 0o400 and key["uid"] == "0"


def _run_sh(script: Path, *args: str, env: dict[str, str]) -> list[str]:
    done = subprocess.run(
        ["sh", str(script), *args], env=env, capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


def test_an_actor_of_one_slot_keeps_its_id_and_seed(tmp_path: Path) -> None:
    """What `hostname: actor-{{.Task.Slot}}` gives through deploy/entrypoint.sh: the id and the
    seed follow the slot alone, so a replaced task of slot 3 is the same actor."""
    for name, body in (("fusion", 'echo "$@"'), ("hostname", 'echo "$FAKE_HOSTNAME"')):
        (tmp_path / name).write_text(f"#!/bin/sh\n{body}\n")
        (tmp_path / name).chmod(0o755)
    script = REPO / "deploy" / "entrypoint.sh"
    seen = {}
    for slot in ("1", "3", "3"):
        host = ACTOR_HOSTNAME.replace("{{.Task.Slot}}", slot)
        env = {"PATH": f"{tmp_path}{os.pathsep}{os.environ['PATH']}", "FAKE_HOSTNAME": host}
        args = _run_sh(script, "actor", env=env)
        assert args[0] == "actor" and args[3:] == ["--id", f"actor-{host}"]
        seen.setdefault(slot, set()).add(args[2])
    assert len(seen["3"]) == 1 and seen["1"] != seen["3"]


def _broken(mutate: Any) -> list[str]:
    compose, stack = load(COMPOSE_FILE), load(STACK_FILE)
    stack = copy.deepcopy(stack)
    mutate(stack)
    return problems(compose, stack)


def _set(path: str, value: Any) -> Any:
    def mutate(stack: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node = stack
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value

    return mutate


def _delete(path: str) -> Any:
    def mutate(stack: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node = stack
        for part in parents:
            node = node[part]
        del node[last]

    return mutate


def _ingress(stack: dict[str, Any]) -> None:
    stack["services"]["router"]["ports"][0]["mode"] = "ingress"


def _literal_password(stack: dict[str, Any]) -> None:
    stack["services"]["actor"]["environment"]["FUSION_ZENOH__PASSWORD"] = "hunter2-0123456789"


@pytest.mark.parametrize(
    ("mutate", "reported"),
    [
        (_delete("services.actor"), "actor: in docker-compose.yml, missing from the stack"),
        (_set("services.replay.deploy.endpoint_mode", "vip"), "replay: endpoint_mode 'vip'"),
        (_ingress, "router: port"),
        (_set("services.learner.restart", "always"), "learner: 'restart' is not for Swarm"),
        (_set("services.actor.profiles", ["x"]), "actor: 'profiles' is not for Swarm"),
        (
            _set("services.learner.deploy.restart_policy", {"condition": "any"}),
            "must be on-failure",
        ),
        (_set("services.actor.hostname", "actor"), "actor: hostname 'actor'"),
        (_set("services.replay.command", ["learner"]), "replay: command"),
        (_set("services.replay.image", "other:tag"), "replay: image"),
        (_set("services.actor.environment.FUSION_PRESET", "paper"), "actor: FUSION_PRESET"),
        (_delete("services.learner.environment.FUSION_LEARNER__CHECKPOINT_DIR"), "CHECKPOINT_DIR"),
        (_literal_password, "puts a password into the environment"),
        (_delete("services.replay.environment.FUSION_ZENOH__PASSWORD_FILE"), "has no"),
        (_set("services.replay.depends_on", {"router": {"condition": "service_healthy"}}), "list"),
        (_set("services.replay.deploy.placement", {}), "replay: not placed by a node label"),
        (_set("networks.default.driver_opts", {"encrypted": ""}), "encrypted overlay"),
        (_set("secrets.fusionrl_actor_password", {"environment": "X"}), "neither external"),
    ],
)
def test_the_checker_reports_a_broken_stack(mutate: Any, reported: str) -> None:
    bad = _broken(mutate)
    assert any(reported in line for line in bad), bad


def test_docker_stack_config_reads_the_stack() -> None:
    """Docker's own loader (the compose 3.x schema of `docker stack deploy`), offline."""
    if shutil.which("docker") is None:
        pytest.skip("no docker CLI")
    env = {"PATH": os.environ["PATH"], "HOME": os.environ.get("HOME", "/tmp")}
    commands = subprocess.run(
        ["docker", "stack", "--help"], capture_output=True, text=True, timeout=60, env=env
    )
    if not re.search(r"^\s+config\s", commands.stdout, re.MULTILINE):
        pytest.skip("this docker CLI has no `docker stack config` (older CLIs lack it)")
    done = subprocess.run(
        ["docker", "stack", "config", "-c", str(STACK_FILE)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    rendered = yaml.safe_load(done.stdout)["services"]
    assert rendered["actor"]["hostname"] == ACTOR_HOSTNAME
    assert rendered["replay"]["deploy"]["endpoint_mode"] == "dnsrr"
