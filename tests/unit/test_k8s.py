"""deploy/k8s, the kustomize base: it renders (`kubectl kustomize` where kubectl is installed,
else the resources that kustomization.yaml lists, read as they are: the base has no generators
or transformers, so both give the same documents, which the first test checks where it can),
every document validates in strict mode against one Kubernetes version, and the roles match
docker-compose.yml: the same image, commands, settings and credentials (docs/cluster.md, "Many
machines"). A broken manifest is refused."""

from __future__ import annotations

import copy
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "docker-compose.yml"
BASE = REPO / "deploy" / "k8s"
# The version the manifests are held to (kubernetes-validate carries its schemas offline).
KUBERNETES_VERSION = "1.32.0"
ROLES = ("router", "replay", "learner", "actor")
WORKLOADS = {
    "router": "Deployment",
    "replay": "StatefulSet",
    "learner": "Job",
    "actor": "Deployment",
}
# The robot profile's passwords: the robot side is not part of the base (its parts stand for
# machines of their own, docs/robot.md), so its router knows the six training users only.
ROBOT_PASSWORDS = frozenset(
    f"FUSIONRL_{user}_PASSWORD"
    for user in ("POLICY", "PLANT", "SENSOR_ROBOT", "SENSOR_CORNER1", "SENSOR_CORNER2")
)


def read_base(base: Path = BASE) -> list[dict[str, Any]]:
    """The documents of the resources kustomization.yaml lists, in its order."""
    kustomization = yaml.safe_load((base / "kustomization.yaml").read_text())
    assert set(kustomization) <= {"apiVersion", "kind", "resources"}, (
        "the base reads without kustomize only while it has resources and nothing else"
    )
    docs = []
    for resource in kustomization["resources"]:
        docs += [d for d in yaml.safe_load_all((base / resource).read_text()) if d]
    return docs


def render(base: Path = BASE) -> list[dict[str, Any]]:
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        return read_base(base)
    done = subprocess.run(
        [kubectl, "kustomize", str(base)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return [d for d in yaml.safe_load_all(done.stdout) if d]


def validation_errors(docs: list[dict[str, Any]]) -> list[str]:
    """``kind/name: why`` for every document the schemas of KUBERNETES_VERSION refuse (strict:
    an unknown field too), or that they do not know."""
    bad = []
    for doc in docs:
        what = f"{doc.get('kind')}/{(doc.get('metadata') or {}).get('name')}"
        try:
            kubernetes_validate.validate(doc, KUBERNETES_VERSION, strict=True)
        except kubernetes_validate.ValidationError as exc:
            path = ".".join(str(p) for p in exc.path)
            bad.append(f"{what}: {path}: {exc.message}")
        except kubernetes_validate.SchemaNotFoundError as exc:
            bad.append(f"{what}: {exc.message}")
    return bad


def _key(doc: dict[str, Any]) -> tuple[str, str]:
    return doc["kind"], doc["metadata"]["name"]


def test_the_base_renders_and_validates() -> None:
    docs = render()
    assert not validation_errors(docs), "\n".join(validation_errors(docs))
    assert sorted(docs, key=_key) == sorted(read_base(), key=_key)
    kinds = {_key(d) for d in docs}
    assert {("Deployment", "router"), ("Service", "router"), ("StatefulSet", "replay")} <= kinds
    assert {
        ("Job", "learner"),
        ("Deployment", "actor"),
        ("ConfigMap", "fusionrl-settings"),
    } <= kinds
    # no credential in the base: the Secrets are the user's (kubectl create secret ...)
    assert "Secret" not in {kind for kind, _ in kinds}


def _by_name(docs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {d["metadata"]["name"]: d for d in docs if d["kind"] in set(WORKLOADS.values())}


def _pod(doc: dict[str, Any]) -> dict[str, Any]:
    return doc["spec"]["template"]["spec"]


def _container(doc: dict[str, Any]) -> dict[str, Any]:
    (container,) = _pod(doc)["containers"]
    return container


def _env(docs: list[dict[str, Any]], container: dict[str, Any]) -> dict[str, Any]:
    """The container's environment: a value, or the valueFrom mapping."""
    maps = {d["metadata"]["name"]: d.get("data", {}) for d in docs if d["kind"] == "ConfigMap"}
    env: dict[str, Any] = {}
    for source in container.get("envFrom") or []:
        env.update(maps[source["configMapRef"]["name"]])
    for var in container.get("env") or []:
        env[var["name"]] = var["value"] if "value" in var else var["valueFrom"]
    return env


def _compose_default(value: str) -> str:
    """A compose value with each ``${VAR:-default}`` as its default."""
    return re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", value)


def _compose_secret_var(value: str) -> str | None:
    match = re.fullmatch(r"\$\{(\w+):[?-][^}]*\}", value)
    return match.group(1) if match else None


def test_the_roles_match_compose() -> None:
    docs = render()
    compose = yaml.safe_load(COMPOSE_FILE.read_text())["services"]
    workloads = _by_name(docs)
    for role in ROLES:
        doc, svc = workloads[role], compose[role]
        assert doc["kind"] == WORKLOADS[role], role
        container = _container(doc)
        assert container["image"] == _compose_default(svc["image"]), role
        # compose's command is the image's CMD, Kubernetes' args; neither sets the entry point
        assert "command" not in container and "entrypoint" not in svc
        extra = ["--id", "$(POD_NAME)"] if role == "actor" else []
        assert container["args"] == svc["command"] + extra, role
        env = _env(docs, container)
        fusion = {k: v for k, v in env.items() if k.startswith("FUSION_")}
        for key, value in (svc.get("environment") or {}).items():
            value = str(value)
            if "PASSWORD" in key:
                var = _compose_secret_var(value)
                if var in ROBOT_PASSWORDS:
                    assert key not in env, (role, key)
                    continue
                ref = env[key]["secretKeyRef"]
                assert ref == {"name": "fusionrl-passwords", "key": var}, (role, key)
                assert not ref.get("optional"), "a missing password must stop the pod"
            elif key.startswith("FUSION_"):
                assert fusion.get(key) == _compose_default(value), (role, key)
        compose_fusion = {k for k in svc.get("environment") or {} if k.startswith("FUSION_")}
        assert set(fusion) == compose_fusion, role
        # the data folders: a volume at each place compose mounts a named volume
        named = {
            v.split(":")[1] for v in svc.get("volumes") or [] if isinstance(v, str) and ":" in v
        }
        mounts = {m["mountPath"] for m in container.get("volumeMounts") or []}
        assert named <= mounts, role
        if "FUSION_ZENOH__TLS_ROOT_CA" in fusion:
            assert "/certs" in mounts
        # compose's healthcheck, as a readiness probe
        check = svc["healthcheck"]["test"]
        probe = container["readinessProbe"]
        if role == "router":
            assert probe["tcpSocket"]["port"] == 7447
        elif check[0] == "CMD":
            assert probe["exec"]["command"] == check[1:], role
        else:  # the actor's, with its id
            assert "$POD_NAME" in probe["exec"]["command"][-1]
        # net.ipv4.tcp_retries2 is an unsafe sysctl in Kubernetes: left out (docs/cluster.md)
        assert "sysctls" not in (_pod(doc).get("securityContext") or {}), role


def test_the_roles_have_their_kubernetes_shapes() -> None:
    docs = render()
    workloads = _by_name(docs)
    replay = workloads["replay"]
    (claim,) = replay["spec"]["volumeClaimTemplates"]
    mounts = {m["name"]: m["mountPath"] for m in _container(replay)["volumeMounts"]}
    assert mounts[claim["metadata"]["name"]] == "/data/replay"
    assert replay["spec"]["replicas"] == 1
    learner = workloads["learner"]
    assert _pod(learner)["restartPolicy"] == "OnFailure"  # its budget's end is final
    actor = _env(docs, _container(workloads["actor"]))
    assert actor["POD_NAME"] == {"fieldRef": {"fieldPath": "metadata.name"}}
    service = next(d for d in docs if _key(d) == ("Service", "router"))
    assert service["spec"]["ports"][0]["port"] == 7447
    assert service["spec"]["selector"] == workloads["router"]["spec"]["selector"]["matchLabels"]
    settings = next(d for d in docs if _key(d) == ("ConfigMap", "fusionrl-settings"))
    assert settings["data"]["FUSION_ZENOH__CONNECT"] == "tls/router:7447"  # the Service's name
    for doc in workloads.values():
        for var in _container(doc).get("env") or []:
            if "PASSWORD" in var["name"]:
                assert "value" not in var, var["name"]  # from the Secret only


def _replicas_two(docs: list[dict[str, Any]]) -> None:
    next(d for d in docs if _key(d) == ("Deployment", "actor"))["spec"]["replicas"] = "two"


def _unknown_field(docs: list[dict[str, Any]]) -> None:
    # a Deployment's field on a Job
    next(d for d in docs if _key(d) == ("Job", "learner"))["spec"]["replicas"] = 1


def _unknown_kind(docs: list[dict[str, Any]]) -> None:
    docs.append({"apiVersion": "v1", "kind": "Actor", "metadata": {"name": "actor-0"}})


@pytest.mark.parametrize(
    ("mutate", "reported"),
    [
        (_replicas_two, "Deployment/actor: spec.replicas: 'two' is not of type 'integer'"),
        (_unknown_field, "Job/learner: spec: Additional properties are not allowed ('replicas'"),
        (_unknown_kind, "Actor/actor-0: Couldn't find schema for kind Actor"),
    ],
)
def test_a_broken_manifest_is_refused(mutate: Any, reported: str) -> None:
    docs = copy.deepcopy(render())
    mutate(docs)
    bad = validation_errors(docs)
    assert any(line.startswith(reported) for line in bad), bad
