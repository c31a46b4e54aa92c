"""Three machines on this one: a network namespace each, its own dockerd in it, joined into one
Docker Swarm (`make swarm-test`, tests/swarm/test_swarm_stack.py).

The layout (every name starts with ``fsw``, every address is in 10.77.0.0/24):

- ``fsw-br``, a namespace holding only the bridge ``br0``: the switch between the machines. It
  is kept out of the host's namespace because the host's dockerd sets the FORWARD policy to
  DROP there, and bridged traffic would pass the host's iptables.
- ``fsw-n1`` .. ``fsw-n3``, the machines: ``eth0`` at 10.77.0.1-3/24, the other end of the veth
  in ``br0``. Each runs a dockerd started with ``nsenter --net=`` (``ip netns exec`` remounts
  /sys, and dockerd then stops with "Devices cgroup isn't mounted"), with its own data root
  (/var/lib/fusion-swarm/nK), exec root and socket (/run/fusion-swarm/nK, nK.sock), no default
  bridge, no iptables, and its containers under the cgroup /fusion-swarm-nK.
- the data roots on a tmpfs mounted at /var/lib/fusion-swarm (16 GiB at most; three copies of
  the image take about 5.5 GB), so loading the image is faster and removing it is one umount.
- ``fsw-host`` on the host at 10.77.0.254/24, its peer in ``br0``: the host reaches a port a
  node publishes (the router's 7447) at that node's address, as an operator's machine would.

:meth:`Nodes.teardown` kills every process of every node, unmounts what its daemon left,
removes the data and exec roots, the namespaces (and with them the veths and the bridge) and
the host's veth, whatever state the nodes are in; :meth:`Nodes.leftovers` lists anything of
that still here (empty after a teardown). It adds no iptables rule, and leftovers checks that
none mentions the 10.77.0.0/24 network.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

PREFIX = "fsw"
BRIDGE_NS = f"{PREFIX}-br"
HOST_LINK = f"{PREFIX}-host"
SUBNET = "10.77.0"
HOST_ADDR = f"{SUBNET}.254"
STATE = Path("/run/fusion-swarm")
DATA = Path("/var/lib/fusion-swarm")


def sh(
    *argv: str, check: bool = True, timeout_s: float = 120, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        list(argv), capture_output=True, text=True, timeout=timeout_s, env=env, check=False
    )
    if check and done.returncode != 0:
        raise AssertionError(
            f"{' '.join(argv)} -> {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        )
    return done


class Node:
    """One machine: its namespace, address and dockerd."""

    def __init__(self, index: int, logs: Path) -> None:
        self.index = index
        self.name = f"n{index}"
        self.netns = f"{PREFIX}-{self.name}"
        self.addr = f"{SUBNET}.{index}"
        self.data_root = DATA / self.name
        self.exec_root = STATE / self.name
        self.sock = STATE / f"{self.name}.sock"
        self.pidfile = STATE / f"{self.name}.pid"
        self.config = STATE / f"{self.name}.json"
        self.cgroup = f"fusion-swarm-{self.name}"
        self.log = logs / f"dockerd-{self.name}.log"
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def host(self) -> str:
        return f"unix://{self.sock}"

    def env(self) -> dict[str, str]:
        """The environment of a docker CLI that talks to this node's dockerd."""
        return {**os.environ, "DOCKER_HOST": self.host}

    def docker(self, *args: str, check: bool = True, timeout_s: float = 120) -> Any:
        return sh("docker", "-H", self.host, *args, check=check, timeout_s=timeout_s)

    # -- the daemon
    def start_daemon(self) -> None:
        self.exec_root.mkdir(parents=True, exist_ok=True)
        self.data_root.mkdir(parents=True, exist_ok=True)
        self.config.write_text("{}\n")  # not the host's /etc/docker/daemon.json
        out = self.log.open("ab")
        self.proc = subprocess.Popen(
            [
                "nsenter",
                f"--net=/var/run/netns/{self.netns}",
                "dockerd",
                "--config-file",
                str(self.config),
                "--data-root",
                str(self.data_root),
                "--exec-root",
                str(self.exec_root),
                "-H",
                self.host,
                "--pidfile",
                str(self.pidfile),
                "--bridge=none",
                "--iptables=false",
                "--cgroup-parent",
                f"/{self.cgroup}",
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        out.close()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            # `docker version`, not `info`: info waits on a swarm manager it cannot reach
            if self.docker("version", check=False, timeout_s=10).returncode == 0:
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.5)
        raise AssertionError(f"dockerd of {self.name} did not start:\n{self.log_tail()}")

    def log_tail(self, n: int = 30) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def pids(self) -> set[int]:
        """Every process of this machine: in its namespace, naming its roots, or in its
        containers' cgroups."""
        found: set[int] = set()
        try:
            ns = os.stat(f"/var/run/netns/{self.netns}").st_ino
        except OSError:
            ns = None
        marks = (str(self.exec_root).encode(), str(self.data_root).encode())
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            pid = int(entry)
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                if any(m in cmd for m in marks):
                    found.add(pid)
                    continue
                if ns is not None and os.stat(f"/proc/{pid}/ns/net").st_ino == ns:
                    found.add(pid)
            except OSError:
                continue
        for procs in Path(f"/sys/fs/cgroup/pids/{self.cgroup}").glob("**/cgroup.procs"):
            try:
                found |= {int(p) for p in procs.read_text().split()}
            except OSError:
                continue
        return found - _ancestors()

    def kill(self) -> None:
        """Power off: SIGKILL every process of the machine, its containers included."""
        for _ in range(5):
            pids = self.pids()
            if not pids:
                break
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.5)
        if self.proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=10)
            self.proc = None

    def stop(self, timeout_s: float = 40) -> None:
        """SIGTERM the daemon (it stops its containers), then kill whatever is left."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=timeout_s)
        self.kill()

    def mounts(self) -> list[str]:
        roots = (str(self.exec_root), str(self.data_root))
        out = []
        for line in Path("/proc/self/mountinfo").read_text().splitlines():
            point = line.split()[4]
            if point.startswith(roots) or point == str(self.exec_root):
                out.append(point)
        return out

    def unmount_and_remove(self) -> None:
        for _ in range(3):
            for point in sorted(self.mounts(), key=len, reverse=True):
                sh("umount", "-l", point, check=False)
        for path in (self.data_root, self.exec_root):
            sh("rm", "-rf", "--one-file-system", str(path), check=False, timeout_s=600)
        for path in (self.sock, self.pidfile, self.config):
            path.unlink(missing_ok=True)
        for cg in sorted(
            Path("/sys/fs/cgroup").glob(f"*/{self.cgroup}/**/"),
            key=lambda p: len(str(p)),
            reverse=True,
        ):
            with contextlib.suppress(OSError):
                cg.rmdir()

    # -- the link
    def link(self, up: bool) -> None:
        sh("ip", "-n", self.netns, "link", "set", "eth0", "up" if up else "down")


class Nodes:
    """The three machines and the bridge between them."""

    def __init__(self, logs: Path, count: int = 3) -> None:
        logs.mkdir(parents=True, exist_ok=True)
        self.logs = logs
        self.nodes = [Node(i, logs) for i in range(1, count + 1)]
        self.torn_down = False

    def __getitem__(self, i: int) -> Node:
        """Node ``i``, counted from 1 as the addresses are."""
        return self.nodes[i - 1]

    @property
    def manager(self) -> Node:
        return self.nodes[0]

    # -- making them
    def make_network(self) -> None:
        sh("ip", "netns", "add", BRIDGE_NS)
        br = ("ip", "-n", BRIDGE_NS)
        sh(*br, "link", "add", "br0", "type", "bridge")
        sh(*br, "link", "set", "br0", "up")
        sh(*br, "link", "set", "lo", "up")
        for node in self.nodes:
            sh("ip", "netns", "add", node.netns)
            peer = f"{node.netns}-b"
            sh(
                "ip",
                "link",
                "add",
                "eth0",
                "netns",
                node.netns,
                "type",
                "veth",
                "peer",
                "name",
                peer,
                "netns",
                BRIDGE_NS,
            )
            sh(*br, "link", "set", peer, "master", "br0", "up")
            ns = ("ip", "-n", node.netns)
            sh(*ns, "link", "set", "lo", "up")
            sh(*ns, "addr", "add", f"{node.addr}/24", "dev", "eth0")
            sh(*ns, "link", "set", "eth0", "up")
        sh(
            "ip",
            "link",
            "add",
            HOST_LINK,
            "type",
            "veth",
            "peer",
            "name",
            f"{HOST_LINK}-b",
            "netns",
            BRIDGE_NS,
        )
        sh(*br, "link", "set", f"{HOST_LINK}-b", "master", "br0", "up")
        sh("ip", "addr", "add", f"{HOST_ADDR}/24", "dev", HOST_LINK)
        sh("ip", "link", "set", HOST_LINK, "up")

    def start(self) -> None:
        """The namespaces, the bridge and a dockerd per node (no swarm yet)."""
        self.teardown()  # what an interrupted run may have left
        self.torn_down = False
        STATE.mkdir(parents=True, exist_ok=True)
        DATA.mkdir(parents=True, exist_ok=True)
        # the data roots in memory: the image loads faster, and the teardown is one umount
        sh("mount", "-t", "tmpfs", "-o", "size=16g,mode=0711", "fusion-swarm", str(DATA))
        self.make_network()
        for node in self.nodes:
            node.start_daemon()

    def form_swarm(self) -> None:
        m = self.manager
        m.docker("swarm", "init", "--advertise-addr", m.addr, "--listen-addr", f"{m.addr}:2377")
        token = m.docker("swarm", "join-token", "-q", "worker").stdout.strip()
        for node in self.nodes[1:]:
            node.docker(
                "swarm",
                "join",
                "--token",
                token,
                "--advertise-addr",
                node.addr,
                "--listen-addr",
                f"{node.addr}:2377",
                f"{m.addr}:2377",
            )

    def node_states(self) -> dict[str, str]:
        """node name (n1..) -> its status in the manager's `docker node ls` (Ready, Down, ...).
        The nodes share this machine's hostname, so they are told apart by their address."""
        m = self.manager
        ids = m.docker("node", "ls", "-q").stdout.split()
        if not ids:
            return {}
        out = m.docker(
            "node", "inspect", "-f", "{{.Status.Addr}} {{.Status.State}}", *ids
        ).stdout.split("\n")
        by_addr = dict(line.split() for line in out if line.strip())
        return {n.name: by_addr[n.addr] for n in self.nodes if n.addr in by_addr}

    def node_ids(self) -> dict[str, str]:
        """node name (n1..) -> swarm node id, by advertised address."""
        m = self.manager
        ids = m.docker("node", "ls", "-q").stdout.split()
        out = m.docker("node", "inspect", "-f", "{{.Status.Addr}} {{.ID}}", *ids).stdout
        by_addr = dict(line.split() for line in out.splitlines() if line.strip())
        return {n.name: by_addr[n.addr] for n in self.nodes if n.addr in by_addr}

    def load_image(self, image: str) -> None:
        saved = subprocess.Popen(["docker", "save", image], stdout=subprocess.PIPE)
        # one save, piped into every node's load through tee-like fan-out
        loads = [
            subprocess.Popen(
                ["docker", "-H", node.host, "load", "-q"],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
            )
            for node in self.nodes
        ]
        assert saved.stdout is not None
        while chunk := saved.stdout.read(1 << 20):
            for load in loads:
                assert load.stdin is not None
                load.stdin.write(chunk)
        for load in loads:
            assert load.stdin is not None
            load.stdin.close()
        assert saved.wait(timeout=300) == 0, "docker save failed"
        for load in loads:
            assert load.wait(timeout=300) == 0, "docker load failed"

    # -- undoing them
    def teardown(self) -> None:
        """Remove everything of the nodes, whatever their state; idempotent."""
        for node in self.nodes:
            try:
                node.stop(timeout_s=20)
            except Exception:  # teardown goes on whatever one step did
                node.kill()
        for node in self.nodes:
            node.unmount_and_remove()
        if _mounted(DATA):
            sh("umount", str(DATA), check=False)
            if _mounted(DATA):
                sh("umount", "-l", str(DATA), check=False)
        for ns in [BRIDGE_NS, *(n.netns for n in self.nodes)]:
            sh("ip", "netns", "del", ns, check=False)
        sh("ip", "link", "del", HOST_LINK, check=False)
        for path in (STATE, DATA):
            with contextlib.suppress(OSError):
                path.rmdir()
        self.torn_down = True

    def leftovers(self) -> list[str]:
        """Everything of the nodes still on this machine: empty after :meth:`teardown`."""
        out = []
        spaces = sh("ip", "netns", "list").stdout.split()
        out += [f"netns {s}" for s in spaces if s.startswith(PREFIX)]
        links = sh("ip", "-o", "link", "show").stdout
        out += [
            f"link {line.split(':')[1].strip()}"
            for line in links.splitlines()
            if f" {PREFIX}-" in line
        ]
        for node in self.nodes:
            out += [f"process {pid} of {node.name}" for pid in node.pids()]
            out += [f"mount {m}" for m in node.mounts()]
            out += [f"path {p}" for p in (node.data_root, node.exec_root, node.sock) if p.exists()]
            out += [
                f"cgroup {cg}"
                for cg in Path("/sys/fs/cgroup").glob(f"*/{node.cgroup}")
                if cg.is_dir()
            ]
        for path in (STATE, DATA):
            if path.exists():
                out.append(f"path {path}")
            if _mounted(path):
                out.append(f"mount {path}")
        for table in ("filter", "nat"):
            rules = sh("iptables-save", "-t", table, check=False).stdout
            out += [f"iptables {r}" for r in rules.splitlines() if SUBNET + "." in r]
        return out


def _mounted(path: Path) -> bool:
    text = Path("/proc/self/mountinfo").read_text()
    return any(line.split()[4] == str(path) for line in text.splitlines())


def _ancestors() -> set[int]:
    """This process and its parents: never counted as a node's (the test runs on the host)."""
    out, pid = set(), os.getpid()
    while pid > 1:
        out.add(pid)
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            break
        pid = int(stat.rsplit(")", 1)[1].split()[1])
    return out
