#!/usr/bin/env bash
# Scripted-expert success rates on LIBERO (issue 18): EPISODES seeds per cell from SEED (default
# 10 seeds from 10: apart from the seeds the experts were developed on, 0-9, and from the
# demonstrations', 25-49), over the perturbations OOD (default none,position,task: the cells the
# issue's 90 % / 80 % targets name). One `vls bench envs --no-speed` JSON per task in OUT, so a
# stopped run resumes with the tasks not yet written.
#   CODE=../bench-<commit> SUITE=libero-goal OUT=runs/experts/libero-goal bash benchmarks/expert_rates.sh
set -u
cd "$(dirname "$0")/.."
CODE=${CODE:-$PWD}
SUITE=${SUITE:-libero-goal}
OUT=${OUT:-runs/experts/$SUITE}
export OMP_NUM_THREADS=1 PYTHONPATH="$CODE/src"
mkdir -p "$OUT"
tasks=$(.venv/bin/python -m vls.cli tasks --suite "$SUITE" --json \
  | .venv/bin/python -c "import json, sys; print(' '.join(t['name'] for t in json.load(sys.stdin)['tasks']))")
for task in $tasks; do
  [ -s "$OUT/$task.json" ] && continue
  .venv/bin/python -m vls.cli bench envs --suite "$SUITE" --tasks "$task" --no-speed \
    --ood "${OOD:-none,position,task}" --episodes "${EPISODES:-10}" --seed "${SEED:-10}" --json \
    > "$OUT/$task.json.part" 2> "$OUT/$task.err" && mv "$OUT/$task.json.part" "$OUT/$task.json"
done
