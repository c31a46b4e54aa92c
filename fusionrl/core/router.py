"""`fusion router`: a zenoh router in a Python process, for local runs and tests.

In compose the official ``eclipse/zenoh`` image plays this part with the configs in deploy/.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping
from typing import Any

import zenoh

from fusionrl.core.config import ZenohConfig
from fusionrl.core.lifecycle import stop_on_signals
from fusionrl.core.session import zenoh_config


def run_router(
    cfg: ZenohConfig,
    *,
    stop: threading.Event | None = None,
    ready_file: str | None = None,
    overlay: Mapping[str, Any] | None = None,
) -> None:
    """Serve until SIGTERM/SIGINT (or ``stop`` is set).

    ``overlay`` maps zenoh config paths to values set last, over ``cfg`` (the secured router
    of :func:`fusionrl.app.security.router_overlay`: usrpwd dictionary, TLS, access control).
    """
    if not cfg.listen:
        raise ValueError("zenoh.listen: a router needs at least one --listen endpoint")
    stop = stop or threading.Event()
    stop_on_signals(stop)
    conf = zenoh_config(cfg, mode="router")
    for path, value in (overlay or {}).items():
        conf.insert_json5(path, json.dumps(value))
    session = zenoh.open(conf)
    try:
        if ready_file:
            with open(ready_file, "w") as f:
                f.write(str(session.zid()))
        print(f"router {session.zid()} listening on {', '.join(cfg.listen)}", flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
