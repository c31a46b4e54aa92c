"""What an evaluation measured and how it scores: the per-episode record
(:class:`EvalResult`, written as ``fusion.eval/1`` JSON), its summary (median and IQR of the
returns, grips, ends within 10 cm: Fig. 4-6), and the score beside the reference policies
(:func:`normalised_score`, :func:`quality`). Pure numpy: nothing here runs an arena.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusionrl.evaluation.errors import EvalError

__all__ = ["WITHIN_M", "EvalResult", "normalised_score", "quality", "summarize"]

# Fig. 6 and the text of Sec. V-C: "All methods end in a 10 cm radius ... in more than half".
WITHIN_M = 0.10


@dataclass
class EvalResult:
    """Per-episode outcomes of one evaluation, in the order of the configurations."""

    returns: np.ndarray  # (N,) float64, undiscounted sum of rewards
    successes: np.ndarray  # (N,) bool, the episode ended with a successful grip
    final_distances: np.ndarray  # (N,) float64 metres, can to grip spot at the episode's end
    lengths: np.ndarray  # (N,) int64 env steps
    sensors: str = "all"
    policy: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    # the loops of LoopBook, per episode; empty in records written before they were measured
    revisits: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    collisions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    loops: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    collision_loops: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def summary(self) -> dict[str, float]:
        """The figures of the report's table (and Fig. 4-6), as plain floats, and the loops'
        (where measured): the share of steps that revisit, the share of episodes that end in a
        loop and in a collision loop, the mean collisions per episode."""
        out = summarize(self.returns, self.successes, self.final_distances)
        if len(self.revisits) and len(self.lengths):
            out.update(
                {
                    "revisit_share": float(self.revisits.sum() / max(1, self.lengths.sum())),
                    "loop_rate": float(np.mean(self.loops)),
                    "collision_loop_rate": float(np.mean(self.collision_loops)),
                    "mean_collisions": float(np.mean(self.collisions)),
                }
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": "fusion.eval/1",
            "policy": self.policy,
            "sensors": self.sensors,
            **self.meta,
            "summary": self.summary(),
            "returns": [float(v) for v in self.returns],
            "successes": [bool(v) for v in self.successes],
            "final_distances_m": [float(v) for v in self.final_distances],
            "lengths": [int(v) for v in self.lengths],
            "revisits": [int(v) for v in self.revisits],
            "collisions": [int(v) for v in self.collisions],
            "loops": [bool(v) for v in self.loops],
            "collision_loops": [bool(v) for v in self.collision_loops],
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> EvalResult:
        known = {
            "schema",
            "policy",
            "sensors",
            "summary",
            "returns",
            "successes",
            "final_distances_m",
            "lengths",
            "revisits",
            "collisions",
            "loops",
            "collision_loops",
        }
        try:
            return cls(
                returns=np.asarray(doc["returns"], dtype=np.float64),
                successes=np.asarray(doc["successes"], dtype=bool),
                final_distances=np.asarray(doc["final_distances_m"], dtype=np.float64),
                lengths=np.asarray(doc.get("lengths", []), dtype=np.int64),
                sensors=str(doc.get("sensors", "all")),
                policy=str(doc.get("policy", "")),
                meta={k: v for k, v in doc.items() if k not in known},
                revisits=np.asarray(doc.get("revisits", []), dtype=np.int64),
                collisions=np.asarray(doc.get("collisions", []), dtype=np.int64),
                loops=np.asarray(doc.get("loops", []), dtype=bool),
                collision_loops=np.asarray(doc.get("collision_loops", []), dtype=bool),
            )
        except KeyError as exc:
            raise EvalError(f"evaluation record lacks {exc.args[0]!r}") from exc


def summarize(
    returns: np.ndarray, successes: np.ndarray, final_distances: np.ndarray
) -> dict[str, float]:
    """Median and interquartile range of the returns (numpy's linear quantiles), success rate,
    share of episodes ending within :data:`WITHIN_M` of the grip spot."""
    r = np.asarray(returns, dtype=np.float64)
    d = np.asarray(final_distances, dtype=np.float64)
    q25, q50, q75 = np.quantile(r, [0.25, 0.5, 0.75])
    return {
        "episodes": float(len(r)),
        "mean_return": float(r.mean()),
        "median_return": float(q50),
        "q25_return": float(q25),
        "q75_return": float(q75),
        "iqr_return": float(q75 - q25),
        "success_rate": float(np.mean(np.asarray(successes, dtype=bool))),
        "within_10cm": float(np.mean(d <= WITHIN_M)),
        "median_final_distance_m": float(np.median(d)),
    }


def normalised_score(returns: np.ndarray, refs: dict[str, Any]) -> float:
    """Per start (return - random) / (scripted - random), median over the starts: 0 is the
    random policy, 1 the scripted controller. A start where scripted is no better than random
    carries no scale and is left out."""
    rand, script = refs["random"].returns, refs["scripted"].returns
    returns = np.asarray(returns, dtype=np.float64)
    if not (len(rand) == len(script) == len(returns)):
        raise EvalError("quality: the references were run on other starts (counts differ)")
    gap = script - rand
    usable = np.abs(gap) > 1e-9
    score = (returns[usable] - rand[usable]) / gap[usable]
    return float(np.median(score)) if score.size else float("nan")


def quality(result: EvalResult, refs: dict[str, Any]) -> dict[str, float]:
    """How good a policy is, beside the references on the same starts.

    ``normalised_score``: per start (return - random) / (scripted - random), median over the
    starts: 0 is the random policy, 1 the scripted controller. Also the policy's median return,
    share within 10 cm, success rate, and each reference's median return (and the random and
    scripted success rates and shares within 10 cm).
    """
    rand, script = refs["random"], refs["scripted"]
    score = normalised_score(result.returns, refs)
    s = result.summary()
    out = {
        "median_return": s["median_return"],
        "within_10cm": s["within_10cm"],
        "success_rate": s["success_rate"],
        "median_final_distance_m": s["median_final_distance_m"],
        "normalised_score": score,
        "stand_still_median_return": float(np.median(refs["stand-still"])),
        "stand_still_within_10cm": float(refs.get("stand-still-within", float("nan"))),
        "stand_still_success_rate": 0.0,  # a grip that is never tried never succeeds
    }
    for name, ref in (("random", rand), ("scripted", script)):
        rs = ref.summary()
        out[f"{name}_median_return"] = rs["median_return"]
        out[f"{name}_within_10cm"] = rs["within_10cm"]
        out[f"{name}_success_rate"] = rs["success_rate"]
    return out
