"""The named presets of ``--preset``: the paper's setup, the quick local run, the quality run.

``REFINE_RECIPE`` (:func:`refine_recipe`) is what ``fusion refine`` lays over its base preset.

``local`` is the embedded default of ``fusion train`` / ``make run``: 35,000 updates, about 5
minutes of training on a 2-core machine (7 minutes with the install and the evaluation).
``fusion`` is ``local`` with the fusion research's recipe (docs/learning.md, "Fusion that
fuses"): the network late-acc-prev (late-acc reading the previous action, beside Table I), the
privileged aux loss, the trunk pre-trained on the can's bearing and the arena's symmetry as
augmentation; about 10 minutes of training on that machine.
``quality`` is the same recipe with 90,000 updates, within 15 minutes on that machine. Under the
no-undo action rule (``fusionrl.core.action_rule.choose``) their policies grip in about 9 of 10
unseen starts, greedily in about 7 of 10 (docs/learning.md). ``paper`` is Sec. V exactly.
README and docs/learning.md give what each measured.
docs/learning.md measures every choice of the recipe below, one lever at a time, with its
learning curve.
"""

from __future__ import annotations

from typing import Any, Literal

__all__ = [
    "FUSION_PRESET",
    "FUSION_RECIPE",
    "LOCAL_PRESET",
    "PAPER_PRESET",
    "PRESETS",
    "QUALITY_PRESET",
    "RECIPE",
    "REFINE_RECIPE",
    "merge_sections",
    "refine_recipe",
]

# The paper's setup, Sec. V: 1M pool, batch 32, 1.5M batches, RMSProp 1e-4, one-step targets,
# epsilon annealed 1 -> 0.1, no guidance.
PAPER_PRESET: dict[str, dict[str, Any]] = {
    "replay": {"capacity": 1_000_000},
    "learner": {"batch_size": 32, "total_updates": 1_500_000, "lr": 1e-4},
}

# The learning recipe (docs/learning.md): what makes late-acc fetch the can within a short budget.
RECIPE: dict[str, dict[str, Any]] = {
    "learner": {
        "gamma": 0.95,  # a horizon of ~20 steps: the distance reward's signal is not drowned
        "lr": 3e-4,  # RMSProp as Sec. V, 3x the paper's step at first,
        "lr_final": 5e-5,  # annealed linearly over the budget: the greedy policy swings less
        # advantage learning: the target less 0.95 x the target net's action gap at s; the
        # optimal policy is the same, the gap between gripping and hovering 20x wider (0.95 ended
        # higher than 0.9 on 5 seeds of 5, docs/learning.md)
        "advantage_alpha": 0.95,
        # DQfD's large margin on the scripted controller's own actions (lambda 1, margin 0.8;
        # docs/learning.md)
        "demo_margin_weight": 1.0,
    },
    "actor": {
        "n_step": 3,  # 3-step returns, cut at a grip, bootstrapped with gamma^k at the limit
        "guided_episode_p": 0.25,  # a quarter of the episodes driven by the scripted controller
        "guided_epsilon": 0.1,
        # ... and the rest of an episode the policy drives, once the grip spot came no nearer
        # to the can over 20 steps (a loop, a wall, hovering): demonstrations where it gets stuck
        "guided_rescue_steps": 20,
        # pacing: 4 env steps per update per actor (2 actors: 8 env steps per minibatch of 32,
        # 4 samples per inserted transition), whatever the machine's speed
        "env_steps_per_update": 4.0,
        "warmup_env_steps": 1_500,
        # ... as one budget for the run, sized for 2 actors: with 40 actors each takes 1/20 of
        # it and the learner keeps its share of the cores (docs/reliability.md)
        "budget_actors": 2,
        "epsilon_decay_updates": 12_000.0,
    },
    "replay": {
        # the other side of the ratio: 32 / (2 actors x 4) = 4 sampled per inserted transition
        "samples_per_insert": 4.0,
        "samples_per_insert_tolerance": 20_000.0,
        # n-step transitions do not share observation rows: two rows each
        "obs_rows_per_transition": 2.0,
    },
}


def merge_sections(*parts: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Section by section, later parts' fields over earlier ones'."""
    out: dict[str, dict[str, Any]] = {}
    for part in parts:
        for section, values in part.items():
            out.setdefault(section, {}).update(values)
    return out


# The quick local run (what `fusion train` uses without --preset). Measured on the 2-core
# development machine: README and docs/training.md give the wall time and the policy's figures.
LOCAL_PRESET: dict[str, dict[str, Any]] = merge_sections(
    RECIPE,
    {
        "learner": {
            # 35,000 updates grip as often as 60,000 on 200 unseen starts (docs/learning.md:
            # -0% [-6, +5] greedy, -1% [-5, +2] under the no-undo rule) in a bit over half the time
            "total_updates": 35_000,
            "publish_period_updates": 100,
            "checkpoint_period_s": 30.0,
            # One torch thread: on 2 busy cores two intra-op threads ran 20x slower.
            "threads": 1,
        },
        "replay": {"capacity": 100_000, "min_size_to_sample": 2_000, "snapshot_period_s": 120.0},
        "actor": {"num_envs": 8},
        "evaluator": {"period_updates": 5_000, "episodes": 50},
        # the wall limit keeps a slower machine inside the 15 minutes of `make run`
        "cluster": {"actors": 2, "wall_limit_s": 600.0, "eval_episodes": 100},
    },
)

# The quality run: the same recipe with 90,000 updates (docs/learning.md: under the
# no-undo rule 92% grips on 200 unseen starts in each of 3 seeds, +3% [-1, +6] over local's).
QUALITY_PRESET: dict[str, dict[str, Any]] = merge_sections(
    LOCAL_PRESET,
    {
        "learner": {"total_updates": 90_000},
        "replay": {"capacity": 300_000},
        "evaluator": {"period_updates": 10_000, "episodes": 100},
        "cluster": {"wall_limit_s": 3_300.0},
    },
)

# The fusion research's recipe over local (docs/learning.md, "Fusion that fuses"; frozen for the
# registered sweep of docs/results_discussion.md): what each line adds was screened there.
FUSION_RECIPE: dict[str, dict[str, Any]] = {
    "learner": {
        "architecture": "late-acc-prev",  # the previous action as an input (beside Table I)
        "aux_weight": 10.0,  # the privileged head on fc1's features: the can's bearing
        "pretrain_bearing_updates": 10_000,  # the trunk fitted to the bearing first
        "corner_swap_p": 0.5,  # the arena's half-turn symmetry swaps the corner lidars
    },
    # the pre-training's 3 minutes come on top of local's training
    "cluster": {"wall_limit_s": 1_500.0},
}

FUSION_PRESET: dict[str, dict[str, Any]] = merge_sections(LOCAL_PRESET, FUSION_RECIPE)

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": PAPER_PRESET,
    "local": LOCAL_PRESET,
    "quality": QUALITY_PRESET,
    "fusion": FUSION_PRESET,
}

# Eq. 3's refinement (Sec. V-C): the learner in mode refine (an acc-dp student initialised from a
# late-acc teacher, DropPath and ray dropout at their defaults), the actors acting greedily.
REFINE_RECIPE: dict[str, dict[str, Any]] = {
    # the bearing pre-training is a DQN run's start (the student starts from its teacher)
    "learner": {"mode": "refine", "architecture": "acc-dp", "pretrain_bearing_updates": 0},
    # the pool is the acting policy's own experience (Sec. V-C), no scripted episodes
    "actor": {"policy": "greedy", "guided_episode_p": 0.0, "guided_rescue_steps": 0},
    # the learning curve on every sensor and on the robot's lidar alone (Fig. 5)
    "evaluator": {"sensors": ["all", "robot"]},
}


def refine_recipe(
    teacher: str, *, data: Literal["teacher", "student"], hide_p: float, epsilon: float
) -> dict[str, dict[str, Any]]:
    """:data:`REFINE_RECIPE` with its teacher and who acts to fill the pool: the teacher (its
    weights file, every sensor: the paper) or the student as it learns, each corner sensor
    hidden from it per episode with probability ``hide_p`` (DAgger, Ross et al. 2011)."""
    acting: dict[str, Any] = (
        {"weights_path": teacher, "architecture": "late-acc", "hide_remote_p": 0.0}
        if data == "teacher"
        else {"weights_path": None, "architecture": "acc-dp", "hide_remote_p": hide_p}
    )
    return merge_sections(
        REFINE_RECIPE,
        {"learner": {"teacher": teacher}, "actor": {"greedy_epsilon": epsilon, **acting}},
    )
