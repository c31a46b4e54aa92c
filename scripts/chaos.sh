#!/usr/bin/env bash
# The long fault suite (docs/reliability.md): tests/tooling/chaos.py with 20 faults of every kind
# at random learner steps of a 6,000-update `fusion train`; a few minutes on 2 cores. As root the
# full-disk case mounts a tmpfs on the run's snapshot folder; otherwise it is skipped, saying so.
# Arguments go to the suite (e.g. --faults 40 --updates 12000 --seed 3 --json; --help lists them).
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python tests/tooling/chaos.py --runs-dir "${CHAOS_RUNS_DIR:-runs/chaos}" "$@"
