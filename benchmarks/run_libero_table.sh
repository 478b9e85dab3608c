#!/usr/bin/env bash
# The LIBERO-PRO table (issue 19) from one frozen commit: libero-spatial under `position`, test
# seeds 2000-2019, grounded keypoints, the bundled libero-spatial-diffusion; base, no-prior, vls.
# Passes of 2, 5, 10, 20 episodes per task, so a run stopped anywhere is balanced across tasks;
# every pass resumes the folder (nothing done is repeated).
#   git worktree add ../bench-cb2e13e cb2e13e      # the code the table's records say
#   CODE=../bench-cb2e13e OUT=runs/tables/libero-spatial-position bash benchmarks/run_libero_table.sh
# To resume the committed rows, copy benchmarks/results_libero/test-cb2e13e/libero-spatial-position
# to OUT first.
set -u
cd "$(dirname "$0")/.."
CODE=${CODE:?set CODE to a worktree of the commit the table runs on}
OUT=${OUT:-runs/tables/libero-spatial-position}
OOD=${OOD:-position}
export OMP_NUM_THREADS=1 PYTHONPATH="$CODE/src"
mkdir -p "$(dirname "$OUT")"
for n in 2 5 10 20; do
  .venv/bin/python -m vls.cli eval --suite libero-spatial --tasks all --ood "$OOD" \
    --methods base,no-prior,vls --episodes $n --seed 2000 --policy libero-spatial-diffusion \
    --keypoints grounding --workers "${WORKERS:-2}" --out "$OUT" --json > "$OUT-$n.json" \
    2> "$OUT-$n.err"
  echo "done $OUT $n $(date)" >> "$(dirname "$OUT")/progress.txt"
done
