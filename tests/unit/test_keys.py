from __future__ import annotations

import pytest

from fusionrl.core.keys import Keys


def test_keys_of_a_run() -> None:
    k = Keys("r1")
    assert k.experience("actor-0") == "fusion/r1/experience/actor-0"
    assert k.experience_all == "fusion/r1/experience/**"
    assert (k.replay_sample, k.weights_latest) == (
        "fusion/r1/replay/sample",
        "fusion/r1/weights/latest",
    )
    assert k.parse_role_id(k.stats("learner", "main")) == ("learner", "main")
    assert k.parse_role_id(k.alive("actor", "a3")) == ("actor", "a3")


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x$y", "**", "a b"])
def test_names_that_would_break_keys_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="not a valid name"):
        Keys(bad)
    with pytest.raises(ValueError, match="not a valid name"):
        Keys().experience(bad)
