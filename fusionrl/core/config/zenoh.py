"""How a process reaches the others: zenoh endpoints, mode and credentials."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, ValidationInfo, field_validator

from fusionrl.core.config.base import RoleConfig
from fusionrl.core.keys import check_name


class ZenohConfig(RoleConfig):
    run: str = Field("default", description="Run name; every key lives under fusion/<run>/.")
    connect: tuple[str, ...] = Field(
        ("tcp/127.0.0.1:7447",), description="Endpoints to connect to, e.g. tcp/HOST:7447."
    )
    listen: tuple[str, ...] = Field((), description="Endpoints this process listens on.")
    mode: str = Field("client", description="zenoh mode: client, peer or router.")
    open_timeout_s: float = Field(
        10.0, gt=0, description="How long open() keeps trying to reach an endpoint."
    )
    shared_memory: bool = Field(
        False,
        description="zenoh shared-memory transport between processes of one host. Off by "
        "default (docs/architecture.md: rare loss/duplication under load; it bypasses TLS).",
    )
    user: str | None = Field(None, description="User name for the router's authentication.")
    password: str | None = Field(
        None, repr=False, description="Password for the router's authentication (never printed)."
    )
    password_file: str | None = Field(
        None,
        description="A file that holds the password instead (its first line; a Docker or "
        "Kubernetes secret, e.g. /run/secrets/...): set this or password, not both.",
    )
    tls_root_ca: str | None = Field(None, description="CA certificate to verify a TLS router.")
    tls_connect_certificate: str | None = Field(
        None, description="Client certificate (PEM) for mutual TLS towards the router."
    )
    tls_connect_private_key: str | None = Field(
        None, description="Private key (PEM) of tls_connect_certificate."
    )
    tls_listen_certificate: str | None = Field(
        None, description="Certificate (PEM) a listening process (the router) presents on tls/."
    )
    tls_listen_private_key: str | None = Field(
        None, description="Private key (PEM) of tls_listen_certificate."
    )
    tls_mtls: bool = Field(
        False,
        description="Mutual TLS, on both sides: a listener demands a client certificate "
        "signed by tls_root_ca; a client presents tls_connect_certificate (zenoh sends it "
        "only with this on).",
    )
    usrpwd_dictionary_file: str | None = Field(
        None,
        description="Listening side: file of user:password lines that clients must match "
        "(fusion deploy router writes it from FUSIONRL_<ROLE>_PASSWORD at start).",
    )
    zenoh_config_file: str | None = Field(
        None,
        description="A zenoh JSON5 config (e.g. deploy/zenoh/acl.json5) laid under the fields "
        "above: the fields win where both set a key.",
    )

    @field_validator("user", "password", mode="before")
    @classmethod
    def _numeric_secret(cls, v: object) -> object:
        # FUSION_ZENOH__PASSWORD=1234 parses as a JSON number; a password is text.
        return str(v) if isinstance(v, int) and not isinstance(v, bool) else v

    @field_validator("password_file")
    @classmethod
    def _password_file(cls, v: str | None, info: ValidationInfo) -> str | None:
        if v is None:
            return v
        if info.data.get("password") is not None:
            raise ValueError("set zenoh.password or zenoh.password_file, not both")
        if not Path(v).is_file():
            raise ValueError(f"{v} is not a readable file")
        return v

    def secret(self) -> str | None:
        """The password: ``password``, or the first line of ``password_file`` (read now, so a
        rotated secret is picked up by the next session)."""
        if self.password_file is not None:
            lines = Path(self.password_file).read_text().splitlines()
            return lines[0].strip() if lines else ""
        return self.password

    # Cross-field checks are field validators on the later field, not a model validator:
    # a model-level error echoes the whole section, password included, into the message.
    @field_validator("shared_memory")
    @classmethod
    def _no_shared_memory_with_tls(cls, v: bool, info: ValidationInfo) -> bool:
        # docs/architecture.md, "Security": shared-memory payloads bypass TLS between processes
        # of one host.
        endpoints = (*info.data.get("connect", ()), *info.data.get("listen", ()))
        tls = [ep for ep in endpoints if ep.startswith(("tls/", "quic/"))]
        if v and tls:
            raise ValueError(
                f"shared memory with TLS endpoint {tls[0]}: shared-memory payloads bypass "
                "TLS encryption; turn one of them off"
            )
        return v

    @field_validator("tls_connect_private_key", "tls_listen_private_key")
    @classmethod
    def _key_with_certificate(cls, v: str | None, info: ValidationInfo) -> str | None:
        cert = str(info.field_name).replace("private_key", "certificate")
        if (info.data.get(cert) is None) != (v is None):
            raise ValueError(f"{cert} and {info.field_name} must be given together")
        return v

    @field_validator("run")
    @classmethod
    def _run_name(cls, v: str) -> str:
        return check_name(v, what="run")

    @field_validator("mode")
    @classmethod
    def _mode(cls, v: str) -> str:
        if v not in ("client", "peer", "router"):
            raise ValueError("mode must be client, peer or router")
        return v

    @field_validator("connect", "listen", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        # An environment variable gives "tcp/a:1,tcp/b:2".
        if isinstance(v, str):
            return tuple(e.strip() for e in v.split(",") if e.strip())
        return v

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for ep in v:
            proto, sep, rest = ep.partition("/")
            if (
                not sep
                or proto not in ("tcp", "tls", "udp", "quic", "unixsock-stream", "ws")
                or not rest
            ):
                raise ValueError(f"endpoint {ep!r} is not PROTO/ADDRESS (e.g. tcp/127.0.0.1:7447)")
        return v
