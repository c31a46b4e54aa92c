#!/usr/bin/env python3
"""Where the Makefile's install takes torch from: the pip arguments of a torch-only install that
runs before ``pip install -e '.[dev]'``, or nothing.

PyPI's torch wheel for Linux x86_64 is a CUDA build of several GB. On a Linux machine without an
NVIDIA GPU (no ``nvidia-smi``) this prints ``--index-url https://download.pytorch.org/whl/cpu
torch==<the pin>``: the CPU build from PyTorch's own index, whose ``<pin>+cpu`` satisfies the
pin, so the project's install after it keeps it. It prints nothing (and pip decides as it
always did) when

- ``FUSION_TORCH_INDEX=pypi`` says so (or ``FUSION_TORCH_INDEX=URL`` names another index,
  which is then used whatever else holds);
- the venv already holds a torch that satisfies the pin;
- pip is told not to use an index at all (``no-index``);
- the system is not Linux (PyPI's macOS and Windows wheels are CPU builds);
- ``nvidia-smi`` is on the PATH (PyPI's CUDA build is the one to have);
- a wheel that satisfies the pin and this interpreter lies in a local place pip is configured
  with (a ``find-links`` folder or a ``file://`` index): pip takes it from there, offline,
  and PyTorch's index is never contacted.

Run it with the venv's interpreter (``.venv/bin/python scripts/torch-index.py``); the reason goes
to stderr in one line, the arguments to stdout. :func:`decide` is the pure decision
(tests/unit/test_torch_index.py); the rest gathers its inputs. docs/developers.md, Installing.
"""

from __future__ import annotations

import html
import os
import platform
import re
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

CPU_INDEX = "https://download.pytorch.org/whl/cpu"
OVERRIDE_ENV = "FUSION_TORCH_INDEX"
REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Decision:
    args: list[str]  # of a torch-only `pip install`; empty: no such step
    reason: str


def torch_pin(dependencies: Iterable[str]) -> str:
    """The exact version of ``torch==X`` among a project's dependencies."""
    for dep in dependencies:
        m = re.fullmatch(r"\s*torch\s*==\s*([^\s;,]+)\s*", dep)
        if m:
            return m.group(1)
    raise ValueError("no exact torch pin (torch==X) among the dependencies")


def _release(version: str) -> tuple[int, ...]:
    """The release numbers of a version, trailing zeros dropped (2.13 == 2.13.0)."""
    public = version.split("+", 1)[0]
    if not re.fullmatch(r"\d+(\.\d+)*", public):
        return (-1,)  # a pre-release, a dev or post release: never equal to a plain pin
    parts = [int(p) for p in public.split(".")]
    while len(parts) > 1 and parts[-1] == 0:
        parts.pop()
    return tuple(parts)


def satisfies(version: str, pin: str) -> bool:
    """``version`` meets ``==pin`` (PEP 440: a local label such as ``+cpu`` is ignored when the
    pin has none)."""
    if "+" in pin:
        return version == pin
    return _release(version) == _release(pin)


def wheel_matches(filename: str, pin: str, supported_tags: set[str] | None) -> bool:
    """A torch wheel's file name that satisfies the pin and, where ``supported_tags``
    (``py-abi-platform`` strings) is given, installs on this interpreter."""
    name = filename.rsplit("/", 1)[-1].split("#", 1)[0]
    if not name.endswith(".whl"):
        return False
    parts = name[: -len(".whl")].split("-")
    if len(parts) not in (5, 6) or parts[0].lower() != "torch":
        return False
    version, (py, abi, plat) = parts[1], parts[-3:]
    if not satisfies(version, pin):
        return False
    if supported_tags is None:
        return True
    return any(
        f"{p}-{a}-{pl}" in supported_tags
        for p in py.split(".")
        for a in abi.split(".")
        for pl in plat.split(".")
    )


def decide(
    pin: str,
    *,
    system: str,
    has_nvidia_smi: bool,
    local_wheels: Iterable[str],
    supported_tags: set[str] | None = None,
    installed: str | None = None,
    no_index: bool = False,
    override: str | None = None,
) -> Decision:
    """The pip arguments of a torch-only install before the project's, or none (see the
    module's docstring for the order of the rules)."""
    requirement = f"torch=={pin}"
    override = (override or "").strip()
    if override.lower() in ("pypi", "default", "none"):
        return Decision([], f"{OVERRIDE_ENV}={override}: torch as pip finds it")
    if override:
        return Decision(["--index-url", override, requirement], f"{OVERRIDE_ENV} names {override}")
    if installed is not None and satisfies(installed, pin):
        return Decision([], f"torch {installed} is installed already")
    if no_index:
        return Decision([], "pip is set to use no index: torch as pip finds it")
    if system != "Linux":
        return Decision([], f"{system}: PyPI's torch wheel is a CPU build")
    if has_nvidia_smi:
        return Decision([], "nvidia-smi found: PyPI's CUDA build of torch")
    for wheel in local_wheels:
        if wheel_matches(wheel, pin, supported_tags):
            return Decision([], f"local wheel {wheel}: pip takes it, no index needed")
    return Decision(
        ["--index-url", CPU_INDEX, requirement],
        f"no NVIDIA GPU (no nvidia-smi) and no local wheel of {requirement}: "
        f"the CPU build from {CPU_INDEX} (not PyPI's multi-GB CUDA build)",
    )


# --- the inputs, from this machine ---------------------------------------------------------


def pip_config(python: str = sys.executable) -> dict[str, list[str]]:
    """``pip config list``'s values by option name (``find-links``, ``extra-index-url``, ...),
    every scope's, the environment's included."""
    try:
        out = subprocess.run(
            [python, "-m", "pip", "config", "list"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return parse_pip_config(out)


def parse_pip_config(text: str) -> dict[str, list[str]]:
    """``scope.option='value ...'`` lines of ``pip config list`` as lists by option name."""
    config: dict[str, list[str]] = {}
    for line in text.splitlines():
        m = re.fullmatch(r"[^=]*\.([\w-]+)='(.*)'", line.strip())
        if m:
            config.setdefault(m.group(1), []).extend(m.group(2).split())
    return config


def _local_path(location: str) -> Path | None:
    if location.startswith("file:"):
        return Path(unquote(urlparse(location).path))
    if "://" in location:
        return None  # a remote index or page: not read here
    return Path(location)


def local_torch_wheels(config: dict[str, list[str]]) -> list[str]:
    """The torch wheels that pip's local sources list: the files of ``find-links`` folders and
    the ``torch/`` pages of ``file://`` indexes."""
    found: list[str] = []
    for location in config.get("find-links", []):
        path = _local_path(location)
        if path is not None and path.is_dir():
            found += sorted(str(p) for p in path.glob("torch-*.whl"))
    for key in ("index-url", "extra-index-url"):
        for location in config.get(key, []):
            path = _local_path(location)
            if path is None or not (path / "torch").is_dir():
                continue
            page = path / "torch" / "index.html"
            if page.is_file():
                text = page.read_text(encoding="utf-8", errors="replace")
                found += [html.unescape(h) for h in re.findall(r'href="([^"]+\.whl)[^"]*"', text)]
            found += sorted(str(p) for p in (path / "torch").glob("torch-*.whl"))
    return found


def supported_tags() -> set[str] | None:
    for module in ("packaging.tags", "pip._vendor.packaging.tags"):
        try:
            tags = __import__(module, fromlist=["sys_tags"])
        except ImportError:
            continue
        return {str(t) for t in tags.sys_tags()}
    return None


def installed_torch() -> str | None:
    from importlib import metadata

    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return None


def _truthy(values: list[str]) -> bool:
    return any(v.lower() in ("1", "true", "yes", "on") for v in values)


def main() -> int:
    with open(REPO / "pyproject.toml", "rb") as f:
        pin = torch_pin(tomllib.load(f)["project"]["dependencies"])
    config = pip_config()
    decision = decide(
        pin,
        system=platform.system(),
        has_nvidia_smi=shutil.which("nvidia-smi") is not None,
        local_wheels=local_torch_wheels(config),
        supported_tags=supported_tags(),
        installed=installed_torch(),
        no_index=_truthy(config.get("no-index", [])),
        override=os.environ.get(OVERRIDE_ENV),
    )
    print(f"torch: {decision.reason}", file=sys.stderr)
    print(" ".join(decision.args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
