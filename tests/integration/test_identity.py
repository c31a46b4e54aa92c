"""Who may speak for whom under the secured router: per-actor users and control/actors.

One `fusion deploy router --actors 2` for the module, on a free loopback port (plain TCP: the
access rules are the same with TLS, tests/integration/test_security.py covers TLS); each test
opens client sessions with one user's credentials, as the roles do.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh
from conftest import secured_router

from fusionrl.app.control import ActorControl, ControlError, request_actors
from fusionrl.app.security import actor_user, users_for
from fusionrl.core.config import ZenohConfig
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session

pytestmark = pytest.mark.integration

KEYS = Keys("ident")
ACTORS = 2
PASSWORDS = {user: f"{user}-pw-0123456789" for user in users_for(actors=ACTORS)}


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    with secured_router(PASSWORDS, "--actors", str(ACTORS)) as ep:
        yield ep


def _cfg(endpoint: str, user: str, password: str | None = None) -> ZenohConfig:
    return ZenohConfig(
        run=KEYS.run,
        connect=(endpoint,),
        user=user,
        password=password or PASSWORDS[user],
        open_timeout_s=3.0,
    )


def _as(endpoint: str, user: str) -> contextlib.AbstractContextManager[zenoh.Session]:
    return open_session(_cfg(endpoint, user))


def _wait(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_shared_actor_login_fails(endpoint: str) -> None:
    cfg = _cfg(endpoint, "actor", "actor-pw-0123456789").model_copy(update={"open_timeout_s": 1.0})
    with pytest.raises(zenoh.ZError), open_session(cfg):
        pytest.fail("the shared actor user logged in to a per-actor router")


def test_an_actor_puts_only_on_its_own_experience_stats_and_token(endpoint: str) -> None:
    """actor-1's credential: its own experience/actor-1 arrives, experience/actor-0 never does;
    the same for stats/actor/<id> and the liveliness token alive/actor/<id>."""
    experience: list[tuple[str, bytes]] = []
    stats: list[str] = []
    alive: list[str] = []
    with (
        _as(endpoint, "replay") as replay,
        _as(endpoint, "monitor") as monitor,
        _as(endpoint, actor_user(1)) as actor1,
    ):
        subs = [
            replay.declare_subscriber(
                KEYS.experience_all,
                lambda s: experience.append((str(s.key_expr), s.payload.to_bytes())),
            ),
            monitor.declare_subscriber(KEYS.stats_all, lambda s: stats.append(str(s.key_expr))),
            monitor.liveliness().declare_subscriber(
                KEYS.alive_all, lambda s: alive.append(str(s.key_expr)), history=True
            ),
        ]
        tokens = []
        try:
            time.sleep(0.3)  # declarations reach the router
            block = zenoh.CongestionControl.BLOCK
            actor1.put(KEYS.experience("actor-0"), b"forged", congestion_control=block)
            actor1.put(KEYS.stats("actor", "actor-0"), b"{}")
            tokens.append(actor1.liveliness().declare_token(KEYS.alive("actor", "actor-0")))
            # the controls: actor-1's own keys pass (sent after the forgeries, same session)
            actor1.put(KEYS.experience("actor-1"), b"own", congestion_control=block)
            actor1.put(KEYS.stats("actor", "actor-1"), b"{}")
            tokens.append(actor1.liveliness().declare_token(KEYS.alive("actor", "actor-1")))
            assert _wait(lambda: len(experience) >= 1 and len(stats) >= 1 and len(alive) >= 1)
            time.sleep(0.3)  # anything forged would have arrived by now
            assert experience == [(KEYS.experience("actor-1"), b"own")]
            assert stats == [KEYS.stats("actor", "actor-1")]
            assert alive == [KEYS.alive("actor", "actor-1")]
        finally:
            for t in tokens:
                t.undeclare()
            for sub in subs:
                sub.undeclare()


def test_an_actor_hears_only_its_own_acknowledgements(endpoint: str) -> None:
    got: dict[str, list[bytes]] = {"actor-0": [], "actor-1": []}
    with (
        _as(endpoint, "replay") as replay,
        _as(endpoint, actor_user(0)) as actor0,
        _as(endpoint, actor_user(1)) as actor1,
    ):
        subs = [
            actor0.declare_subscriber(
                KEYS.replay_ack("actor-0"), lambda s: got["actor-0"].append(s.payload.to_bytes())
            ),
            # actor-1 listens on actor-0's acknowledgements: the router never lets it
            actor1.declare_subscriber(
                KEYS.replay_ack("actor-0"), lambda s: got["actor-1"].append(s.payload.to_bytes())
            ),
        ]
        try:
            time.sleep(0.3)
            replay.put(KEYS.replay_ack("actor-0"), b"ack")
            assert _wait(lambda: got["actor-0"] == [b"ack"]), got
            time.sleep(0.3)
            assert got["actor-1"] == []
        finally:
            for sub in subs:
                sub.undeclare()


def test_control_actors_obeys_only_the_supervisor_and_the_operator(endpoint: str) -> None:
    """The supervisor answers; the operator's and the supervisor's own `n` apply; an actor's,
    the learner's, the replay's or the monitor's query reaches nobody; an actor's queryable on
    control/actors never answers the operator (it cannot forge the supervisor's reply); a value
    above the supervisor's maximum gets an error reply naming it."""
    control = ActorControl(2, KEYS, max_actors=8)
    with (
        _as(endpoint, "supervisor") as supervisor,
        _as(endpoint, actor_user(0)) as actor0,
    ):
        queryable = supervisor.declare_queryable(KEYS.control_actors, control.on_query)
        forged = actor0.declare_queryable(
            KEYS.control_actors,
            lambda q: q.reply(KEYS.control_actors, json.dumps({"target": 99})),
        )
        try:
            time.sleep(0.3)
            for user in (actor_user(0), actor_user(1), "learner", "replay", "monitor"):
                with pytest.raises(ControlError, match="no supervisor answered"):
                    request_actors(_cfg(endpoint, user), 7, timeout_s=0.5)
                assert control.describe()["target"] == 2, user
            with _as(endpoint, "operator") as operator:
                replies = list(operator.get(KEYS.control_actors + "?n=3", timeout=3.0))
            assert [json.loads(r.ok.payload.to_bytes())["target"] for r in replies] == [3]
            assert control.describe()["target"] == 3
            body = request_actors(_cfg(endpoint, "supervisor"), 4, timeout_s=3.0)
            assert body["target"] == 4
            with pytest.raises(ControlError, match=r"n=9 is above cluster.max_actors=8"):
                request_actors(_cfg(endpoint, "operator"), 9, timeout_s=3.0)
            assert control.describe()["target"] == 4
        finally:
            forged.undeclare()
            queryable.undeclare()
