#!/usr/bin/env bash
# The steering evaluation of issue 6: methods side by side on the same frozen policies and seeds.
# Usage: EPISODES=20 MW_EPISODES=10 ABL_EPISODES=4 WORKERS=2 bash benchmarks/eval_steering.sh [OUT]
# EPISODES per task and method for the tabletop table, MW_EPISODES for Meta-World, ABL_EPISODES
# for the ablations and the particle sweep (each defaults to EPISODES). SEED is the first seed:
# 2000 and up is the test range for tables (1000-1999 is for tuning and traces: the evaluation
# protocol). Every run folder is resumable (rerun the same command after a kill); `vls report`
# per folder names the commit(s) the episodes ran on and the paired tests.
set -euo pipefail
cd "$(dirname "$0")/.."
VLS=.venv/bin/vls
OUT=${1:-runs/steering}
EPISODES=${EPISODES:-20}
MW_EPISODES=${MW_EPISODES:-$EPISODES}
ABL_EPISODES=${ABL_EPISODES:-$EPISODES}
WORKERS=${WORKERS:-2}
SEED=${SEED:-2000}
mkdir -p "$OUT"
METHODS=${METHODS:-base,no-prior,itps,itps-b10,dynaguide,vls}
for ood in position instruction; do
  $VLS eval --suite tabletop --tasks all --ood "$ood" --methods "$METHODS" --episodes "$EPISODES" \
    --seed "$SEED" --workers "$WORKERS" --out "$OUT/tabletop-$ood" --json > "$OUT/tabletop-$ood.json"
  $VLS report "$OUT/tabletop-$ood"
done
$VLS eval --suite metaworld --tasks all --ood position --methods "$METHODS" \
  --episodes "$MW_EPISODES" --seed "$SEED" --workers "$WORKERS" --out "$OUT/metaworld-position" --json \
  > "$OUT/metaworld-position.json"
$VLS report "$OUT/metaworld-position"
# the oracle rows beside both position tables: vls and no-prior again on the same episodes from
# exact simulator keypoints (`--keypoints state`; `vls report` names them "<method> (oracle)"
# and pairs them with the grounded rows), so the cost of perception is visible
$VLS eval --suite tabletop --tasks all --ood position --methods vls,no-prior --keypoints state \
  --episodes "$EPISODES" --seed "$SEED" --workers "$WORKERS" --out "$OUT/tabletop-position" --json \
  > "$OUT/tabletop-position-oracle.json"
$VLS report "$OUT/tabletop-position"
$VLS eval --suite metaworld --tasks all --ood position --methods vls,no-prior --keypoints state \
  --episodes "$MW_EPISODES" --seed "$SEED" --workers "$WORKERS" --out "$OUT/metaworld-position" \
  --json > "$OUT/metaworld-position-oracle.json"
$VLS report "$OUT/metaworld-position"
# ablations and the particle sweep on the tabletop position suite
$VLS eval --suite tabletop --tasks all --ood position \
  --methods vls,vls-no-grad,vls-no-fk,vls-no-rbf,vls-no-adaptive,vls-no-schmitt,vls-sample \
  --particles "${PARTICLES:-1,2,5,10,20}" --episodes "$ABL_EPISODES" --seed "$SEED" \
  --workers "$WORKERS" \
  --out "$OUT/tabletop-position-ablations" --json > "$OUT/tabletop-position-ablations.json"
$VLS report "$OUT/tabletop-position-ablations"
