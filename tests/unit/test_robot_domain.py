"""The ROS domain of ``--wire ros2`` (docs/robot.md, ROS 2 topics): ``--ros-domain-id`` over
``robot.ros_domain_id`` (TOML, FUSION_ROBOT__*, --set) over the environment's ``ROS_DOMAIN_ID``
over 0, as every robot part and ``fusion robot record`` read it; a ROS_DOMAIN_ID that is no
whole number in 0..232 fails at start naming the variable. (tests/integration/test_robot_ros.py
runs ``fusion robot`` and ``fusion robot record`` on a domain given only by ROS_DOMAIN_ID.)"""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from fusionrl.app.cli import app
from fusionrl.core.config import ConfigError
from fusionrl.robot.cli import LinkOptions
from fusionrl.robot.config import ROS_DOMAIN_MAX, ros_domain_default, ros_domain_from_env


@pytest.mark.parametrize(
    ("raw", "domain"), [(None, None), ("", None), ("  ", None), ("0", 0), ("7", 7), (" 42\n", 42)]
)
def test_ros_domain_id_is_read_as_ros_2_reads_it(raw: str | None, domain: int | None) -> None:
    env = {} if raw is None else {"ROS_DOMAIN_ID": raw}
    assert ros_domain_from_env(env) == domain
    assert ros_domain_from_env({"ROS_DOMAIN_ID": str(ROS_DOMAIN_MAX)}) == 232


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ("abc", "'abc' is not a whole number"),
        ("-1", "'-1' is not a whole number"),
        ("7.0", "'7.0' is not a whole number"),
        ("1_0", "'1_0' is not a whole number"),
        ("233", "233 is not in 0..232"),
        ("99999999999999999999", "is not in 0..232"),
    ],
)
def test_a_bad_ros_domain_id_names_the_variable(raw: str, message: str) -> None:
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID") as err:
        ros_domain_from_env({"ROS_DOMAIN_ID": raw})
    assert message in str(err.value)


def test_the_option_and_the_settings_override_the_variable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    ros = LinkOptions(wire="ros2")
    assert ros.config().ros_domain_id == 17
    assert LinkOptions(wire="ros2", ros_domain_id=3).config().ros_domain_id == 3
    assert ros.config({"ros_domain_id": 4}).ros_domain_id == 4  # robot.ros_domain_id
    assert LinkOptions().config({"wire": "ros2"}).ros_domain_id == 17  # the wire from settings
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert ros.config().ros_domain_id == 0
    # the fusion wire speaks no ROS: the variable is neither read nor checked
    assert ros_domain_default({"wire": "fusion"}, {"ROS_DOMAIN_ID": "abc"}) == {"wire": "fusion"}


def test_a_bad_variable_fails_a_part_at_start_naming_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "robot7")
    with pytest.raises(typer.Exit) as stop:
        LinkOptions(wire="ros2").config()
    assert stop.value.exit_code == 2
    assert "ROS_DOMAIN_ID: 'robot7' is not a whole number" in capsys.readouterr().err
    # the option overrides it, so it is not read
    assert LinkOptions(wire="ros2", ros_domain_id=5).config().ros_domain_id == 5
    assert LinkOptions().config().wire == "fusion"


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save

    path = tmp_path_factory.mktemp("robot") / "acc-dp.safetensors"
    return save(
        path, make_q_network("acc-dp", seed=1), architecture="acc-dp", version=1, learner_step=0
    )


@pytest.mark.parametrize("raw", ["abc", "233"])
@pytest.mark.parametrize("part", ["launcher", "sensor", "record"])
def test_the_commands_refuse_a_bad_variable_before_anything_starts(
    tmp_path: Path, weights: Path, part: str, raw: str
) -> None:
    argv = {
        "launcher": ["robot", "--weights", str(weights), "--wire", "ros2"],
        "sensor": ["robot", "sensor", "--sensor", "robot", "--wire", "ros2"],
        "record": ["robot", "record", "--out-dir", str(tmp_path / "bag")],
    }[part]
    result = CliRunner().invoke(app, argv, env={"ROS_DOMAIN_ID": raw})
    assert result.exit_code == 2, result.output
    assert "ROS_DOMAIN_ID" in result.stderr and raw in result.stderr
    assert "Traceback" not in result.output and not (tmp_path / "bag").exists()
