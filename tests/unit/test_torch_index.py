"""scripts/torch-index.py: where the Makefile's install takes torch from.

The decision is pure: the system, whether ``nvidia-smi`` is on the PATH, the torch wheels pip's
local sources hold, this interpreter's tags, an installed torch, pip's ``no-index`` and the
``FUSION_TORCH_INDEX`` override in; the arguments of a torch-only ``pip install`` (or none) out.
"""

from __future__ import annotations

import importlib.util
import re
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "torch-index.py"

_spec = importlib.util.spec_from_file_location("torch_index", SCRIPT)
assert _spec is not None and _spec.loader is not None
ti = importlib.util.module_from_spec(_spec)
sys.modules["torch_index"] = ti
_spec.loader.exec_module(ti)

PIN = "2.13.0"
TAGS = {"cp311-cp311-manylinux_2_28_x86_64", "cp311-abi3-manylinux_2_28_x86_64", "py3-none-any"}
CPU_WHEEL = "/opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl"
CPU_ARGS = ["--index-url", "https://download.pytorch.org/whl/cpu", "torch==2.13.0"]


def decide(**kw):
    base = dict(system="Linux", has_nvidia_smi=False, local_wheels=[], supported_tags=TAGS)
    base.update(kw)
    return ti.decide(PIN, **base)


def test_a_cpu_only_linux_machine_without_a_local_wheel_gets_the_cpu_index() -> None:
    d = decide()
    assert d.args == CPU_ARGS
    assert "nvidia-smi" in d.reason and "CPU build" in d.reason


def test_this_machine_a_local_cpu_wheel_of_the_pin_needs_no_index() -> None:
    """The development machine: no GPU, the CPU wheel in pip's find-links folder. PyTorch's
    index is unreachable from it, so nothing may point pip there."""
    d = decide(local_wheels=[CPU_WHEEL])
    assert d.args == []
    assert CPU_WHEEL in d.reason


def test_a_gpu_machine_keeps_pypi() -> None:
    assert decide(has_nvidia_smi=True).args == []


@pytest.mark.parametrize("system", ["Darwin", "Windows"])
def test_other_systems_keep_pypi(system: str) -> None:
    assert decide(system=system).args == []


def test_a_torch_already_installed_is_kept() -> None:
    assert decide(installed="2.13.0+cpu").args == []
    assert decide(installed="2.12.1").args == CPU_ARGS


def test_no_index_is_left_to_pip() -> None:
    assert decide(no_index=True).args == []


@pytest.mark.parametrize(
    "wheel",
    [
        "/w/torch-2.14.1-cp311-cp311-manylinux_2_28_x86_64.whl",  # another version
        "/w/torch-2.13.0+cpu-cp312-cp312-manylinux_2_28_x86_64.whl",  # another Python
        "/w/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_aarch64.whl",  # another machine
        "/w/torch-2.13.0rc1-cp311-cp311-manylinux_2_28_x86_64.whl",  # a pre-release
        "/w/torchvision-0.28.0-cp311-cp311-manylinux_2_28_x86_64.whl",  # another project
        "/w/torch-2.13.0.tar.gz",  # not a wheel
    ],
)
def test_a_local_wheel_that_does_not_satisfy_the_pin_or_the_interpreter_is_ignored(
    wheel: str,
) -> None:
    assert decide(local_wheels=[wheel]).args == CPU_ARGS


def test_a_plain_pypi_wheel_of_the_pin_on_disk_is_also_taken_locally() -> None:
    assert decide(local_wheels=["torch-2.13.0-cp311-cp311-manylinux_2_28_x86_64.whl"]).args == []


def test_the_override() -> None:
    assert decide(override="pypi").args == []
    assert decide(override="https://download.pytorch.org/whl/cu128").args == [
        "--index-url",
        "https://download.pytorch.org/whl/cu128",
        "torch==2.13.0",
    ]
    # an override wins over a local wheel and a GPU alike
    assert decide(override="pypi", local_wheels=[], has_nvidia_smi=False).args == []
    assert decide(override="", local_wheels=[]).args == CPU_ARGS


def test_versions_against_the_pin() -> None:
    assert ti.satisfies("2.13.0+cpu", "2.13.0")
    assert ti.satisfies("2.13", "2.13.0")
    assert not ti.satisfies("2.13.1", "2.13.0")
    assert not ti.satisfies("2.13.0rc1", "2.13.0")
    assert not ti.satisfies("2.13.0+cu128", "2.13.0+cpu")


def test_the_pin_is_read_from_pyproject() -> None:
    with open(REPO / "pyproject.toml", "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    pin = ti.torch_pin(deps)
    assert f"torch=={pin}" in deps
    with pytest.raises(ValueError):
        ti.torch_pin(["numpy>=2", "torch>=2"])


def test_pip_config_and_local_sources(tmp_path: Path) -> None:
    """find-links folders and file:// indexes are read; remote indexes are not contacted."""
    links = tmp_path / "wheels"
    links.mkdir()
    (links / "torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl").write_bytes(b"")
    (links / "numpy-2.0.0-cp311-cp311-manylinux_2_28_x86_64.whl").write_bytes(b"")
    index = tmp_path / "simple"
    (index / "torch").mkdir(parents=True)
    (index / "torch" / "index.html").write_text(
        '<a href="../../files/torch-2.14.1-cp311-cp311-manylinux_2_28_x86_64.whl#sha256=ab">'
        "torch-2.14.1-cp311-cp311-manylinux_2_28_x86_64.whl</a>"
    )
    text = (
        f"global.find-links='{links}'\n"
        f"global.extra-index-url='file://{index} https://example.invalid/simple'\n"
        ":env:.default-timeout='180'\n"
    )
    config = ti.parse_pip_config(text)
    assert config["find-links"] == [str(links)]
    assert config["extra-index-url"] == [f"file://{index}", "https://example.invalid/simple"]
    wheels = ti.local_torch_wheels(config)
    assert [Path(w).name for w in wheels] == [
        "torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl",
        "torch-2.14.1-cp311-cp311-manylinux_2_28_x86_64.whl",
    ]
    assert decide(local_wheels=wheels).args == []
    assert decide(local_wheels=wheels[1:]).args == CPU_ARGS


def test_the_makefile_runs_it_before_the_project_install() -> None:
    rule = re.search(r"^\$\(STAMP\):.*?(?=^\S)", (REPO / "Makefile").read_text(), re.M | re.S)
    assert rule is not None
    body = rule.group(0)
    assert "scripts/torch-index.py" in body
    assert body.index("scripts/torch-index.py") < body.index("-e '.[dev]'")
