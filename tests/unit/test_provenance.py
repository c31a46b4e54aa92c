"""Provenance in the learner's TensorBoard run: the version, the git commit and whether the
tree was dirty, the package versions and every resolved setting, as hparams of the same run
as the scalars (read back from the event file with TensorBoard's own reader)."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path
from typing import Any

from fusionrl.core.config import load_settings
from fusionrl.core.provenance import git_state, hparams


class _Sink:
    def __init__(self) -> None:
        self.records: list[dict[str, Any]] = []

    def due(self, period_s: float) -> bool:
        return True

    def publish(self, record: dict[str, Any]) -> None:
        self.records.append(record)


def test_hparams_flatten_the_settings_with_the_commit_and_versions() -> None:
    settings = load_settings(
        None, {"learner": {"gamma": 0.97}, "zenoh": {"password": "s3cret", "user": "learner"}}
    )
    values = hparams(settings)
    assert values["version"] == importlib.metadata.version("fusionrl")
    assert values["versions.torch"] == importlib.metadata.version("torch")
    assert values["git.commit"] == (git_state()["commit"] or "null")
    assert values["learner.gamma"] == 0.97
    assert values["zenoh.password"] == "<redacted>" and "s3cret" not in str(values)
    assert all(isinstance(v, str | int | float | bool) for v in values.values())


def test_the_learner_writes_them_into_its_tensorboard_run(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    from fusionrl.learner.learner import _TensorBoard

    values = hparams(load_settings(None, {"learner": {"gamma": 0.97}}))
    board = _TensorBoard(_Sink(), str(tmp_path), hparams=values)
    board.publish({"learner/learner_steps": 10, "learner/loss": 0.5})
    board.close()

    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert [e.value for e in events.Scalars("learner/loss")] == [0.5]  # the same run
    content = events.PluginTagToContent("hparams")
    data = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    got = data.session_start_info.hparams
    assert got["learner.gamma"].number_value == 0.97
    assert got["git.commit"].string_value == values["git.commit"]
    assert got["versions.torch"].string_value == values["versions.torch"]
    if isinstance(values["git.dirty"], bool):  # None (no git): written as the text "null"
        assert got["git.dirty"].number_value == values["git.dirty"]  # torch writes 1 or 0
