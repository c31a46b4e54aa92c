"""A router that cannot be reached ends a command with one clear line, not a traceback."""

from __future__ import annotations

import subprocess

import pytest
from conftest import child_env, free_port, fusion_argv

from fusionrl.app.cli import zenoh_error_message

pytestmark = pytest.mark.integration


def test_an_unreachable_router_is_one_error_line_with_exit_code_2() -> None:
    port = free_port()  # nothing listens there
    env = {**child_env(), "FUSION_ZENOH__OPEN_TIMEOUT_S": "1"}
    proc = subprocess.run(
        fusion_argv("monitor", "--connect", f"tcp/127.0.0.1:{port}"),
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    first, hint = proc.stderr.strip().splitlines()[:2]
    assert first.startswith("error: zenoh: Unable to connect") and f"127.0.0.1:{port}" in first
    assert ".rs:" not in first  # zenoh's Rust source location is cut off
    assert "zenoh.connect" in hint and "zenoh.password" in hint


def test_the_message_keeps_zenohs_words_and_adds_the_hint_only_for_connections() -> None:
    msg = zenoh_error_message(
        RuntimeError("Unable to connect to any of [x]. Timeout! at a/b.rs:388.")
    )
    assert msg.splitlines()[0] == "error: zenoh: Unable to connect to any of [x]. Timeout!"
    assert "zenoh.open_timeout_s" in msg
    assert zenoh_error_message(RuntimeError("key expression is invalid")) == (
        "error: zenoh: key expression is invalid"
    )
