"""How long a zenoh router stops routing when peers vanish with data queued to them.

Needs root and iptables (it drops loopback packets). A router, a queryable answering 50 KB, 12
subscribers of a 1.1 MB message published 5 times a second (congestion control ``drop``), and a
client that publishes it and queries the queryable every 50 ms; ``--lost-at`` seconds in, six
subscribers' packets are dropped and the six killed, so no FIN or RST reaches the router. Prints
the longest query before and after the loss, as JSON. docs/cluster.md, "When a machine or a link
fails", has the figures and what they mean.

    sudo python scripts/dead_peer_stall.py --tcp-retries2 3
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

SUBSCRIBERS, LOST = 12, 6
WEIGHTS_BYTES, REPLY_BYTES = 1_100_000, 50_000


def _config(mode: str, port: int, lease_ms: int | None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    endpoints = json.dumps([f"tcp/127.0.0.1:{port}"])
    if mode == "router":
        conf.insert_json5("listen/endpoints", endpoints)
    else:
        conf.insert_json5("connect/endpoints", endpoints)
        conf.insert_json5("connect/timeout_ms", "10000")
    if lease_ms:
        conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    return conf


def _serve(role: str, port: int, lease_ms: int | None) -> None:
    """One child process: the router, the queryable or a subscriber, until SIGTERM."""
    # blocked before zenoh starts its threads, so that they inherit the mask and sigwait gets it
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
    session = zenoh.open(_config("router" if role == "router" else "client", port, lease_ms))
    payload = b"x" * REPLY_BYTES
    if role == "replay":
        session.declare_queryable("stall/sample", lambda q: q.reply("stall/sample", payload))
    elif role == "sub":
        session.declare_subscriber("stall/weights", lambda sample: None)
    signal.sigwait({signal.SIGTERM, signal.SIGINT})
    session.close()


def _local_ports(pid: int, port: int) -> list[int]:
    out = subprocess.run(
        ["ss", "-tnpH", "state", "established", f"( dport = :{port} )"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return [
        int(line.split()[2].rsplit(":", 1)[1]) for line in out.splitlines() if f"pid={pid}," in line
    ]


def _drop_rules(ports: list[int], add: bool) -> None:
    for p in ports:
        for match in ("--sport", "--dport"):
            rule = ["INPUT", "-i", "lo", "-p", "tcp", match, str(p), "-j", "DROP"]
            subprocess.run(["iptables", "-I" if add else "-D", *rule], check=add)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def measure(duration_s: float, lost_at_s: float, lease_ms: int | None) -> dict[str, object]:
    port = _free_port()
    me = [sys.executable, __file__, "--serve"]
    lease = ["--lease-ms", str(lease_ms)] if lease_ms else []
    children = [subprocess.Popen([*me, "router", "--port", str(port), *lease])]
    time.sleep(1.0)
    children.append(subprocess.Popen([*me, "replay", "--port", str(port), *lease]))
    subs = [subprocess.Popen([*me, "sub", "--port", str(port), *lease]) for _ in range(SUBSCRIBERS)]
    children += subs
    dropped: list[int] = []
    session = zenoh.open(_config("client", port, lease_ms))
    try:
        time.sleep(3.0)
        pub = session.declare_publisher(
            "stall/weights", congestion_control=zenoh.CongestionControl.DROP
        )
        weights = b"w" * WEIGHTS_BYTES
        t0 = time.monotonic()
        last_put, lost, latencies = 0.0, False, []
        while time.monotonic() - t0 < duration_s:
            now = time.monotonic()
            if not lost and now - t0 >= lost_at_s:
                for proc in subs[:LOST]:
                    ports = _local_ports(proc.pid, port)
                    _drop_rules(ports, add=True)
                    dropped += ports
                time.sleep(0.5)
                for proc in subs[:LOST]:
                    proc.kill()
                lost = True
            if now - last_put > 0.2:
                pub.put(weights)
                last_put = now
            start = time.monotonic()
            for _ in session.get("stall/sample", timeout=60.0):
                pass
            latencies.append((start - t0, time.monotonic() - start))
            time.sleep(0.05)
        before = [lat for t, lat in latencies if t < lost_at_s]
        after = [lat for t, lat in latencies if t >= lost_at_s]
        return {
            "lease_ms": lease_ms or 10000,
            "tcp_retries2": int(Path("/proc/sys/net/ipv4/tcp_retries2").read_text()),
            "longest_query_before_s": round(max(before), 3),
            "longest_query_after_s": round(max(after), 3),
            "slow_queries": [[round(t, 1), round(lat, 2)] for t, lat in latencies if lat > 1.0],
        }
    finally:
        session.close()
        for proc in children:
            proc.terminate()
        for proc in children:
            proc.wait(timeout=30)
        _drop_rules(dropped, add=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--serve", choices=("router", "replay", "sub"), help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--lease-ms", type=int, default=None, help="zenoh lease (default 10000)")
    ap.add_argument(
        "--tcp-retries2",
        type=int,
        default=None,
        help="set net.ipv4.tcp_retries2 for the run (restored after)",
    )
    ap.add_argument("--duration-s", type=float, default=45.0)
    ap.add_argument("--lost-at-s", type=float, default=8.0)
    args = ap.parse_args()
    if args.serve:
        _serve(args.serve, args.port, args.lease_ms)
        return
    if os.geteuid() != 0:
        sys.exit("needs root: it drops loopback packets with iptables")
    sysctl = "/proc/sys/net/ipv4/tcp_retries2"
    saved = Path(sysctl).read_text().strip()
    try:
        if args.tcp_retries2 is not None:
            Path(sysctl).write_text(str(args.tcp_retries2))
        print(json.dumps(measure(args.duration_s, args.lost_at_s, args.lease_ms)))
    finally:
        Path(sysctl).write_text(saved)


if __name__ == "__main__":
    main()
