"""Run by tests/cluster/test_compose_stack.py on the host, with one role's FUSION_ZENOH__*
settings: two sessions of that user through the router, one subscribed to the run's weights,
the other putting a marker there. Prints what the subscriber received, as JSON.

Two sessions, not one: a session delivers its own puts to its own subscribers without the
router, and the router's access control is what is tested.
"""

from __future__ import annotations

import json
import time

from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session

MARKER = b"fusionrl-cluster-test: not weights"


def main() -> None:
    settings = load_settings()
    key = Keys(settings.zenoh.run).weights
    got = {"learner_weights_received": 0, "marker_received": 0}

    def on_sample(sample: object) -> None:
        payload = sample.payload.to_bytes()  # type: ignore[attr-defined]
        got["marker_received" if payload == MARKER else "learner_weights_received"] += 1

    with open_session(settings.zenoh) as listener, open_session(settings.zenoh) as writer:
        sub = listener.declare_subscriber(key, on_sample)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            writer.put(key, MARKER)
            time.sleep(0.5)
            if got["learner_weights_received"] >= 2:  # the learner's weights do arrive
                break
        time.sleep(1.0)
        sub.undeclare()
    print(json.dumps(got))


if __name__ == "__main__":
    main()
