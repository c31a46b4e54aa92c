"""How a process reaches the others: zenoh endpoints, mode and credentials."""

from __future__ import annotations

from pydantic import Field, field_validator

from fusion.config.base import RoleConfig
from fusion.keys import check_name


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
        "default (ZENOH.md: rare loss/duplication under load; it bypasses TLS).",
    )
    user: str | None = Field(None, description="User name for the router's authentication.")
    password: str | None = Field(None, description="Password for the router's authentication.")
    tls_root_ca: str | None = Field(None, description="CA certificate to verify a TLS router.")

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
