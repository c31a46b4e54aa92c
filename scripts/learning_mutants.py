"""Break learning on purpose, one way at a time, and show the learning test's criteria fail.

    python scripts/learning_mutants.py none|sign|action|cut

Each case monkeypatches one function of the shipped steps, the ones `fusion train`'s actor and
learner loops call (fusionrl.actors.acting.ActorStep, fusionrl.learner.step.Learner and the rules
under it), then trains the `local` recipe through `fusion probe` (the same two steps joined in one
process) for the learning test's 10,000 updates (tests/integration/test_learning.py) and prints the
test's three criteria. docs/learning.md, "The learning test", has the measured figures.
"""

from __future__ import annotations

import sys

import numpy as np

from fusionrl.app.probe import probe
from fusionrl.arena import world
from fusionrl.core.config import load_settings
from fusionrl.evaluation import draw_configs


def break_learning(which: str) -> None:
    if which == "none":  # the figures of the unbroken code, for comparison
        return
    if which == "sign":  # y = r - gamma V(s') instead of r + gamma V(s')
        import fusionrl.learner.rules as rules

        target = rules.double_dqn_target

        def flipped(*args, **kwargs):  # type: ignore[no-untyped-def]
            y = target(*args, **kwargs)
            reward = args[2]
            return reward - (y - reward)

        rules.double_dqn_target = flipped  # type: ignore[assignment]
    elif which == "action":  # the stored action is one index off
        import fusionrl.actors.acting as acting

        assemble = acting.assemble_transitions

        def shifted(obs, actions, *args, **kwargs):  # type: ignore[no-untyped-def]
            return assemble(obs, (np.asarray(actions) + 1) % world.NUM_ACTIONS, *args, **kwargs)

        acting.assemble_transitions = shifted  # type: ignore[assignment]
    elif which == "cut":  # a grip no longer ends the n-step return (nor the bootstrap)
        import fusionrl.actors.nstep as nstep

        push = nstep.NStepReturns.push

        def no_cut(self, step):  # type: ignore[no-untyped-def]
            step.terminated[:] = False
            return push(self, step)

        nstep.NStepReturns.push = no_cut  # type: ignore[method-assign]
    else:
        raise SystemExit(f"unknown case {which!r}: none, sign, action or cut")


def main() -> None:
    which = sys.argv[1] if len(sys.argv) > 1 else ""
    break_learning(which)
    # as the learning test: the local recipe without the margin, which would teach the
    # controller's actions by imitation alone and hide a broken TD update
    settings = load_settings(preset="local", overrides={"learner": {"demo_margin_weight": 0.0}})
    configs = draw_configs(50, 4242)
    start = float(np.median(world.can_distances(configs[:, :3], configs[:, 3:])))
    for r in probe(
        settings, updates=10_000, eval_every=10_000, eval_episodes=50, eval_seed=4242, seed=0
    ):
        ok = (
            r["median_final_distance_m"] < 0.8 * start,
            r["within_10cm"] >= 0.25,
            r["success_rate"] >= 0.06,
        )
        shown = {
            k: round(r[k], 3) for k in ("within_10cm", "success_rate", "median_final_distance_m")
        }
        print(which, shown, "criteria", ok, "test passes" if all(ok) else "TEST FAILS")


if __name__ == "__main__":
    main()
