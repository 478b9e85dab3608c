#!/usr/bin/env bash
# The LIBERO-PRO steering table (issue 19): the bundled LIBERO policies (benchmarks/train_libero.sh)
# steered under LIBERO-PRO's `position` and `task` perturbations, beside LIBERO itself (`none`).
# Usage: SUITES="libero-spatial" OODS="none position task" EPISODES=20 WORKERS=2 \
#          bash benchmarks/eval_libero.sh [OUT]
# Test seeds 2000-2019 = init states 0-19 of each task (the demonstrations began in 25-49).
# Keypoints are grounded from the agentview and wrist RGB-D views (the protocol's default);
# every folder is resumable (rerun the same command after a kill) and `vls report` names the
# commits its episodes ran on.
set -euo pipefail
cd "$(dirname "$0")/.."
VLS=.venv/bin/vls
OUT=${1:-benchmarks/results_libero}
SUITES=${SUITES:-libero-spatial}
OODS=${OODS:-none position task}
EPISODES=${EPISODES:-20}
WORKERS=${WORKERS:-2}
SEED=${SEED:-2000}
METHODS=${METHODS:-base,no-prior,vls}
KIND=${KIND:-diffusion}
export OMP_NUM_THREADS=1
mkdir -p "$OUT"
for suite in $SUITES; do
  for ood in $OODS; do
    dir="$OUT/$suite-$KIND-$ood"
    $VLS eval --suite "$suite" --tasks all --ood "$ood" --methods "$METHODS" \
      --episodes "$EPISODES" --seed "$SEED" --policy "${POLICY:-$suite-$KIND}" \
      --keypoints grounding --workers "$WORKERS" --out "$dir" --json > "$dir.json"
    $VLS report "$dir"
  done
done
