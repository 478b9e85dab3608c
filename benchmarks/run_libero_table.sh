#!/usr/bin/env bash
# The LIBERO-PRO table (issue 19) from one frozen commit: one suite (SUITE, default
# libero-spatial) under `position` (or OOD=task), test seeds 2000-2019, grounded keypoints, the
# suite's bundled policy (POLICY, default <suite>-diffusion).
# base, no-prior and vls in passes of 2, 5, 10, 20 episodes per task; the baselines (itps,
# dynaguide: BASELINES=, empty for none) in passes up to 10, so a run stopped anywhere is
# balanced across tasks; every pass resumes the folder (nothing done is repeated). PASSES=
# picks the passes (default "2 5 10 20"; "2 5 10" stops at 10 per task, to balance two
# perturbations first).
#   git worktree add ../bench-<commit> <commit>      # the code the table's records say
#   CODE=../bench-<commit> OUT=runs/tables/libero-spatial-position bash benchmarks/run_libero_table.sh
# To resume committed rows, copy their folder (benchmarks/results_libero/test-<commit>/...) to
# OUT first.
set -u
cd "$(dirname "$0")/.."
CODE=${CODE:?set CODE to a worktree of the commit the table runs on}
OUT=${OUT:-runs/tables/libero-spatial-position}
OOD=${OOD:-position}
SUITE=${SUITE:-libero-spatial}
POLICY=${POLICY:-$SUITE-diffusion}
METHODS=${METHODS:-base,no-prior,vls}
BASELINES=${BASELINES-itps,dynaguide}  # BASELINES= (empty): none
export OMP_NUM_THREADS=1 PYTHONPATH="$CODE/src"
mkdir -p "$(dirname "$OUT")"
for n in ${PASSES:-2 5 10 20}; do
  methods=$METHODS
  if [ -n "$BASELINES" ] && [ "$n" -le 10 ]; then methods="$METHODS,$BASELINES"; fi
  .venv/bin/python -m vls.cli eval --suite "$SUITE" --tasks all --ood "$OOD" \
    --methods "$methods" --episodes $n --seed 2000 --policy "$POLICY" \
    --keypoints grounding --workers "${WORKERS:-2}" --out "$OUT" --json > "$OUT-$n.json" \
    2> "$OUT-$n.err"
  echo "done $OUT $n $(date)" >> "$(dirname "$OUT")/progress.txt"
done
