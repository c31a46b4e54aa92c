"""Deployment commands: certificates, secrets, the secured Python router, healthchecks.

``fusion certs DIR`` makes a development CA and certificates; ``fusion deploy ...`` holds the
rest (docs/cluster.md walks through them in the order a cluster needs them).
"""

from __future__ import annotations

import os
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["register"]

from fusionrl.core.options import (
    ConfigOpt,
    ListenOpt,
    RunOpt,
    SetOpt,
    parse_sets,
    settings_or_exit,
    zenoh_overrides,
)

deploy_app = typer.Typer(help="Deployment: the secured router, secrets, healthchecks, configs.")


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def certs(
    out_dir: Annotated[Path, typer.Argument(help="Folder for the CA, router and client files.")],
    host: Annotated[
        list[str] | None,
        typer.Option("--host", help="Extra name or IP of the router in its certificate."),
    ] = None,
    days: Annotated[int, typer.Option(help="Validity in days.")] = 365,
    force: Annotated[bool, typer.Option(help="Replace existing files.")] = False,
) -> None:
    """Make a development CA and router/client certificates (keys mode 0600)."""
    from fusionrl.app.security import SecurityError, make_dev_certificates

    try:
        paths = make_dev_certificates(out_dir, hosts=host or (), days=days, force=force)
    except SecurityError as exc:
        raise _fail(str(exc)) from exc
    for p in paths.values():
        typer.echo(str(p))


@deploy_app.command("router")
def secure_router(
    run: RunOpt = None,
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    certs_dir: Annotated[
        Path | None,
        typer.Option("--certs", help="Folder of fusion certs (enables TLS on tls/ endpoints)."),
    ] = None,
    mtls: Annotated[bool, typer.Option(help="Also demand client certificates.")] = False,
    ready_file: Annotated[
        Path | None, typer.Option(help="Write the router id here once it listens.")
    ] = None,
    actors: Annotated[
        int,
        typer.Option(
            "--actors",
            help="Per-actor users actor-0..actor-<N-1> (FUSIONRL_ACTOR_<i>_PASSWORD), each "
            "allowed its own experience/<id> only; 0: all actors share the actor user.",
        ),
    ] = 0,
    robot: Annotated[
        bool,
        typer.Option(
            "--robot",
            help="Also the robot side's users: policy, plant and sensor-<s> per sensor node "
            "(FUSIONRL_POLICY_PASSWORD, FUSIONRL_PLANT_PASSWORD, FUSIONRL_SENSOR_<S>_PASSWORD), "
            "each allowed its own robot keys only.",
        ),
    ] = False,
    set_: SetOpt = None,
) -> None:
    """The secured router in Python: a password per role, TLS, access control per role.

    Passwords come from FUSIONRL_<ROLE>_PASSWORD; a missing one stops it before it listens.
    """
    from fusionrl.app.security import SecurityError, TlsFiles, passwords_from_env, router_overlay
    from fusionrl.app.security import write_dictionary_file as write_dict
    from fusionrl.core.router import run_router

    settings = settings_or_exit(config, {"zenoh": zenoh_overrides(run, None, listen)}, sets=set_)
    try:
        passwords = passwords_from_env(actors=actors, robot=robot)
        tls = TlsFiles.from_dir(certs_dir) if certs_dir else None
        if tls is None and any(ep.startswith("tls/") for ep in settings.zenoh.listen):
            raise SecurityError("a tls/ endpoint needs --certs DIR (make one with fusion certs)")
    except SecurityError as exc:
        raise _fail(str(exc)) from exc
    with tempfile.TemporaryDirectory(prefix="fusion-router-") as tmp:
        dictionary = write_dict(Path(tmp) / "usrpwd.txt", passwords)
        overlay = router_overlay(
            dictionary_file=str(dictionary), tls=tls, mtls=mtls, actors=actors, robot=robot
        )
        try:
            run_router(
                settings.zenoh, ready_file=str(ready_file) if ready_file else None, overlay=overlay
            )
        except ValueError as exc:
            raise _fail(str(exc)) from exc


@deploy_app.command("secrets")
def write_secrets(
    env_file: Annotated[Path, typer.Option(help="Where to write the variables.")] = Path(".env"),
    force: Annotated[bool, typer.Option(help="Replace an existing file.")] = False,
    actors: Annotated[
        int,
        typer.Option(
            "--actors",
            help="Per-actor passwords FUSIONRL_ACTOR_<i>_PASSWORD for actor-0..actor-<N-1> "
            "(for fusion deploy router --actors N) instead of the shared actor one.",
        ),
    ] = 0,
    robot: Annotated[
        bool,
        typer.Option(
            "--robot",
            help="Also the robot side's passwords (for fusion deploy router --robot): "
            "policy, plant, sensor-robot, sensor-corner1, sensor-corner2.",
        ),
    ] = False,
) -> None:
    """Write a random password per role (FUSIONRL_<ROLE>_PASSWORD) to an env file, mode 0600.

    docker compose reads ``.env`` next to docker-compose.yml; keep the file out of git.
    """
    from fusionrl.app.security import SecurityError, password_env, users_for

    if env_file.exists() and not force:
        raise _fail(f"{env_file} exists; pass --force to replace it")
    try:
        users = users_for(actors=actors, robot=robot)
    except SecurityError as exc:
        raise _fail(f"--actors: {exc}") from exc
    lines = [f"{password_env(user)}={secrets.token_urlsafe(24)}\n" for user in users]
    fd = os.open(env_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("# fusionrl cluster credentials (fusion deploy secrets). Never commit.\n")
        f.writelines(lines)
    typer.echo(f"wrote {len(lines)} passwords to {env_file}")


@deploy_app.command("check-env")
def check_env(
    actors: Annotated[
        int, typer.Option("--actors", help="Check per-actor passwords for N actors instead.")
    ] = 0,
    robot: Annotated[
        bool, typer.Option("--robot", help="Also check the robot side's passwords.")
    ] = False,
) -> None:
    """Exit 2 naming each missing FUSIONRL_<ROLE>_PASSWORD; 0 when all are set."""
    from fusionrl.app.security import SecurityError, passwords_from_env

    try:
        passwords_from_env(actors=actors, robot=robot)
    except SecurityError as exc:
        raise _fail(str(exc)) from exc
    typer.echo("credentials: every role has a password")


# Where render-router-config writes without --out-dir: under runs/ in the current folder, not
# into the source tree (which an installed package does not have).
DEFAULT_ROUTER_CONFIG_DIR = Path("runs/deploy/zenoh")


@deploy_app.command("render-router-config")
def render_router_config(
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out-dir",
            help="Folder of the zenoh configs (in a checkout, deploy/zenoh regenerates the "
            "committed ones).",
        ),
    ] = DEFAULT_ROUTER_CONFIG_DIR,
) -> None:
    """Write router-secure.json5 and acl.json5 (the committed ones: deploy/zenoh) from
    fusionrl/app/security/."""
    from fusionrl.app.security import access_control, dump_json5, render_router_json5

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "router-secure.json5").write_text(render_router_json5())
    acl = (
        "// Access control per role for a zenoh router (GENERATED from fusionrl/app/security/ by\n"
        "// `fusion deploy render-router-config`). Usable as FUSION_ZENOH__ZENOH_CONFIG_FILE\n"
        "// of `fusion router` together with a usrpwd dictionary file.\n"
        + dump_json5({"access_control": access_control()})
        + "\n"
    )
    (out_dir / "acl.json5").write_text(acl)
    typer.echo(f"wrote {out_dir / 'router-secure.json5'} and {out_dir / 'acl.json5'}")


def check_health(
    role: str,
    ident: str | None = None,
    *,
    config: Path | None = None,
    sets: list[str] | None = None,
    timeout_s: float = 3.0,
) -> str:
    """The key of a live ``role`` (or ``role/ident``) liveliness token; raises when none.

    Uses the process's own settings (FUSION_ZENOH__* in a container) for a short session.
    Imports zenoh and pydantic only, never torch: compose runs it every few seconds.
    """
    from fusionrl.core.config import load_settings
    from fusionrl.core.keys import Keys
    from fusionrl.core.session import open_session

    settings = load_settings(config, parse_sets(sets))
    keys = Keys(settings.zenoh.run)
    selector = keys.alive(role, ident) if ident else f"{keys.prefix}/alive/{role}/*"
    deadline = time.monotonic() + timeout_s
    cfg = settings.zenoh.model_copy(update={"open_timeout_s": timeout_s})
    with open_session(cfg) as session:
        while True:
            replies = session.liveliness().get(selector, timeout=max(0.1, timeout_s / 3))
            alive = [str(r.ok.key_expr) for r in replies if r.ok is not None]
            if alive:
                return alive[0]
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no liveliness token on {selector} within {timeout_s} s")
            time.sleep(0.2)


def healthcheck_main(argv: list[str]) -> int:
    """``ROLE [ID]`` -> exit status 0 (healthy) or 1; the image's ``healthcheck`` entry."""
    if not 1 <= len(argv) <= 2:
        print("usage: healthcheck ROLE [ID]", file=sys.stderr)
        return 2
    try:
        key = check_health(argv[0], argv[1] if len(argv) == 2 else None)
    except Exception as exc:  # zenoh's ZError, a timeout, a bad setting: all mean unhealthy
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    print(f"healthy: {key}")
    return 0


@deploy_app.command("healthcheck")
def healthcheck(
    role: Annotated[str, typer.Argument(help="Role whose liveliness token must exist.")],
    ident: Annotated[
        str | None, typer.Option("--id", help="One member's id (default: any).")
    ] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    timeout_s: Annotated[float, typer.Option(help="How long to wait for an answer (s).")] = 3.0,
) -> None:
    """Exit 0 when a ``ROLE`` (or ``ROLE/ID``) liveliness token is alive; 1 otherwise."""
    try:
        key = check_health(role, ident, config=config, sets=set_, timeout_s=timeout_s)
    except Exception as exc:
        typer.echo(f"unhealthy: {exc}", err=True)
        raise typer.Exit(1) from exc
    typer.echo(f"healthy: {key}")


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add ``fusion certs`` and the ``fusion deploy`` group to the CLI root."""
    del bench_app  # no benchmarks here
    app.command("certs")(certs)
    app.add_typer(deploy_app, name="deploy")
