#!/usr/bin/env bash
# Reproduce the experiments of the paper's Sec. V on this machine, resumably:
#   1. train the six DQN architectures of Table I (`fusion train`, the recipe of
#      docs/learning.md), late-acc with the quality preset as the delivered model and teacher,
#   2. refine acc-dp from the trained late-acc (Eq. 3, `fusion refine`),
#   3. evaluate every model on every sensor set, and the random baseline (`fusion eval`),
#   4. export each run's summary and scalars to results/runs/ (small, committed), then draw
#      the figures and write its page from results/ alone (`fusion report`), by default
#      docs/sweep/single-seed/single-seed.md: docs/results.md is the five-seed sweep's page
#      (`fusion sweep`, docs/experiments.md), which this one-seed-per-model run must not overwrite.
#
# Every step skips what already exists (results/<model>.safetensors, results/evals/*.json), and
# a stopped training run resumes from its checkpoint (--resume), so the script can be stopped
# and started again at any point without losing a run. Settings come from the environment:
#
#   scripts/reproduce.sh                                      # the recipe's budgets
#   ARCHS="single late-acc" UPDATES=20000 scripts/reproduce.sh  # a subset, another budget
#
# The paper trained 1.5M minibatches of 32 per model (Sec. V) and refined for 1M more on 5M
# teacher samples; docs/experiments.md says which budget fits this machine.
set -euo pipefail

cd "$(dirname "$0")/.."

UPDATES=${UPDATES:-}                          # minibatches per DQN run; empty: the preset's
REFINE_UPDATES=${REFINE_UPDATES:-100000}      # refinement minibatches (paper: 1,000,000)
REFINE_SAMPLES=${REFINE_SAMPLES:-300000}      # refinement experience pool (paper: 5,000,000)
REFINE_DATA=${REFINE_DATA:-student}           # who fills it: student (DAgger) or teacher (paper)
ACTORS=${ACTORS:-}                            # actor processes per run; empty: the preset's
ENVS=${ENVS:-}                                # arenas per actor; empty: the preset's
WALL=${WALL:-86400}                           # per-run wall limit, s (the budget should end it)
PRESET=${PRESET:-local}                       # base settings of fusion train / refine
LATE_ACC_PRESET=${LATE_ACC_PRESET:-quality}   # the delivered late-acc (and acc-dp's teacher)
# Optional override of the recipe's exploration schedule (e-folding in learner updates).
if [[ -n "${EPSILON_DECAY_UPDATES:-}" ]]; then
    export FUSION_ACTOR__EPSILON_DECAY_UPDATES=$EPSILON_DECAY_UPDATES
fi
ARCHS=${ARCHS:-"single early-small early-large late-concat late-conv late-acc"}
SENSOR_SETS=${SENSOR_SETS:-"all robot robot+corner1 robot+corner2"}
RESULTS=${RESULTS:-results}
RUNS=${RUNS:-runs/reproduce}
DOCS=${DOCS:-docs/sweep/single-seed}
PAGE=${PAGE:-single-seed.md}
if [[ -z "${FUSION:-}" ]]; then
    if [[ -x .venv/bin/fusion ]]; then FUSION=.venv/bin/fusion; else FUSION=fusion; fi
fi
PY=${PY:-.venv/bin/python}
[[ -x "$PY" ]] || PY=python3

# Options passed only where set, so that the preset decides otherwise.
opts=()
[[ -n "$UPDATES" ]] && opts+=(--updates "$UPDATES")
[[ -n "$ACTORS" ]] && opts+=(--actors "$ACTORS")
[[ -n "$ENVS" ]] && opts+=(--envs "$ENVS")
mkdir -p "$RESULTS/evals" "$RUNS"
log() { printf '[reproduce %s] %s\n' "$(date -u +%H:%M:%S)" "$*" >&2; }

# Copy runs/<run>/policy.safetensors to results/ once the run ended by its budget or wall limit.
collect() {
    local run_dir=$1 dest=$2
    "$PY" - "$run_dir" "$dest" <<'EOF'
import json, shutil, sys
from pathlib import Path
run_dir, dest = Path(sys.argv[1]), Path(sys.argv[2])
summary = json.loads((run_dir / "summary.json").read_text())
if summary.get("ended_by") not in ("budget", "wall-limit") or not summary.get("policy"):
    sys.exit(f"{run_dir}: ended by {summary.get('ended_by')!r} without final weights; rerun to resume")
tmp = dest.with_name(dest.name + ".tmp")
shutil.copyfile(summary["policy"], tmp)
tmp.replace(dest)
print(f"{dest}: {summary['learner_steps']} learner steps, {summary['env_steps']} env steps, "
      f"{summary['train_wall_s']} s")
EOF
}

# 1. DQN training (Eq. 2 with double Q-learning), one run per architecture.
for arch in $ARCHS; do
    dest="$RESULTS/$arch.safetensors"
    if [[ -f "$dest" ]]; then log "$arch: $dest exists, skipped"; continue; fi
    preset=$PRESET
    [[ "$arch" == late-acc ]] && preset=$LATE_ACC_PRESET
    log "$arch: training, preset $preset ${UPDATES:+$UPDATES updates}"
    "$FUSION" train --preset "$preset" --run "repro-$arch" --runs-dir "$RUNS" --resume \
        --architecture "$arch" ${opts[@]+"${opts[@]}"} --wall-limit-s "$WALL"
    collect "$RUNS/repro-$arch" "$dest"
done

# 2. DropPath refinement of late-acc into acc-dp (Eq. 3).
if [[ -f "$RESULTS/acc-dp.safetensors" ]]; then
    log "acc-dp: exists, skipped"
elif [[ -f "$RESULTS/late-acc.safetensors" ]]; then
    log "acc-dp: refining $REFINE_UPDATES updates on $REFINE_SAMPLES samples of the $REFINE_DATA"
    "$FUSION" refine --preset "$PRESET" --teacher "$RESULTS/late-acc.safetensors" \
        --out "$RESULTS/acc-dp.safetensors" --run repro-acc-dp --runs-dir "$RUNS" --resume \
        --updates "$REFINE_UPDATES" --samples "$REFINE_SAMPLES" --data "$REFINE_DATA" \
        ${ACTORS:+--actors "$ACTORS"} ${ENVS:+--envs "$ENVS"} --wall-limit-s "$WALL" --no-eval
else
    log "acc-dp: no $RESULTS/late-acc.safetensors to refine from, skipped"
fi

# 3. Greedy evaluation from the 100 fixed start configurations, every sensor set.
"$FUSION" eval --weights random --out "$RESULTS/evals/random__all.json" --skip-existing >/dev/null
sets=()
for set in $SENSOR_SETS; do sets+=(--sensors "$set"); done
for model in $ARCHS acc-dp; do
    weights="$RESULTS/$model.safetensors"
    [[ -f "$weights" ]] || continue
    # One process per model for all its sensor sets (torch's start-up is paid once).
    "$FUSION" eval --weights "$weights" "${sets[@]}" --out-dir "$RESULTS/evals" --skip-existing \
        >/dev/null
    log "$model: evaluated on $SENSOR_SETS"
done

# 4. Figures 3-6, the table and the claims check.
# The runs' summaries and scalars go to $RESULTS/runs (committed): the page rebuilds from them.
"$FUSION" report --evals "$RESULTS/evals" --runs "$RESULTS/runs" --export-from "$RUNS" \
    --out-dir "$DOCS" --name "$PAGE"
log "done: $DOCS/$PAGE"
