"""The one place that builds a zenoh session from :class:`ZenohConfig`.

Multicast scouting is always off (docs/architecture.md, "Sessions and scouting": unrelated sessions
find each other otherwise); processes connect to explicit endpoints. Use :func:`open_session` as a
context manager: a zenoh session that is not closed can hang the process at exit.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator

import zenoh

from fusionrl.core.config import ZenohConfig


def zenoh_config(cfg: ZenohConfig, *, mode: str | None = None) -> zenoh.Config:
    # A JSON5 file (cfg.zenoh_config_file, e.g. an access-control template) lies underneath;
    # every key set below wins over it.
    if cfg.zenoh_config_file:
        conf = zenoh.Config.from_file(cfg.zenoh_config_file)
    else:
        conf = zenoh.Config()
    chosen = mode or cfg.mode
    conf.insert_json5("mode", json.dumps(chosen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    if cfg.connect and chosen != "router":
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if chosen == "client":
        # Keep retrying the router instead of failing at once (docs/architecture.md, "Sessions
        # and scouting": open() fails at once while the router is down unless a timeout is set).
        conf.insert_json5("connect/timeout_ms", json.dumps(int(cfg.open_timeout_s * 1000)))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(cfg.shared_memory)))
    password = cfg.secret()
    if cfg.user is not None or password is not None:
        if not cfg.user or not password:
            raise ValueError("zenoh.user and zenoh.password (or password_file) go together")
        conf.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": cfg.user, "password": password})
        )
    if cfg.tls_root_ca:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(cfg.tls_root_ca))
    _insert_security(conf, cfg)
    return conf


def _insert_security(conf: zenoh.Config, cfg: ZenohConfig) -> None:
    """TLS certificates, mutual TLS and the user/password dictionary (docs/cluster.md)."""
    tls_keys = {
        "connect_certificate": cfg.tls_connect_certificate,
        "connect_private_key": cfg.tls_connect_private_key,
        "listen_certificate": cfg.tls_listen_certificate,
        "listen_private_key": cfg.tls_listen_private_key,
    }
    for key, value in tls_keys.items():
        if value:
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    if cfg.tls_mtls:
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    if cfg.usrpwd_dictionary_file:
        conf.insert_json5(
            "transport/auth/usrpwd/dictionary_file", json.dumps(cfg.usrpwd_dictionary_file)
        )
    if any(ep.startswith(("tls/", "quic/")) for ep in (*cfg.connect, *cfg.listen)):
        # docs/architecture.md, "Security": shared-memory payloads bypass TLS between processes
        # of one host.
        conf.insert_json5("transport/shared_memory/enabled", "false")


@contextlib.contextmanager
def open_session(cfg: ZenohConfig, *, mode: str | None = None) -> Iterator[zenoh.Session]:
    """Open a session and always close it."""
    session = zenoh.open(zenoh_config(cfg, mode=mode))
    try:
        yield session
    finally:
        session.close()
