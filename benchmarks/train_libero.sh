#!/usr/bin/env bash
# The recipe for the bundled LIBERO base policies (issue 19): one multi-task, instruction-
# conditioned policy per suite, on the suite's state vector, from scripted-expert demonstrations.
# Usage: SUITES="libero-spatial libero-goal" KINDS="diffusion flow" bash benchmarks/train_libero.sh [WORK]
#
# Layouts: LIBERO's 50 init states per task are split. Demonstrations start from init states
# 25-49 (seeds 25-49 and 75-99: two demonstrations per layout, each with its own action noise
# and fixture placement), 50 per task as LIBERO has; tables run on init states 0-19 (test
# seeds 2000-2019) and tuning on 20-24 (dev seeds 1020-1024), layouts no demonstration began in.
# Episodes the expert fails are kept in the files and left out of training.
# Cost on the 2-core machine (2026-12-15): collecting spatial, two runs side by side, 20 min;
# training, one core each, see BENCHMARKS.md.
set -euo pipefail
cd "$(dirname "$0")/.."
VLS=.venv/bin/vls
WORK=${1:-runs/libero}
SUITES=${SUITES:-libero-spatial libero-goal}
KINDS=${KINDS:-diffusion flow}
STEPS=${STEPS:-12000}
DEST=src/vls/checkpoints
mkdir -p "$WORK"
export OMP_NUM_THREADS=1
for suite in $SUITES; do
  s=${suite#libero-}
  for seed in 25 75; do  # resumable: a rerun keeps the task files already recorded
    $VLS collect --suite "$suite" --tasks all --episodes 25 --seed "$seed" --noise 0.1 \
      --out "$WORK/demos-$s-s$seed" --json > "$WORK/collect-$s-s$seed.json" &
  done
  wait
  for kind in $KINDS; do  # resumable from the last saved step
    $VLS train --data "$WORK/demos-$s-s25,$WORK/demos-$s-s75" --policy "$kind" --preset small \
      --steps "$STEPS" --obs-hidden 256,128 --language all-MiniLM-L6-v2 --seed 0 \
      --out "$WORK/$suite-$kind" --json > "$WORK/train-$s-$kind.json" &
  done
  wait
  # The DynaGuide baseline's dynamics model (issue 21): trained on the policy's own
  # demonstrations; goal embeddings from 10 demonstrations per task on the dev layouts 20-24
  # (seeds 20-24 and 70-74), apart from the test layouts; 3000 steps as on the tabletop
  for seed in 20 70; do
    $VLS collect --suite "$suite" --tasks all --episodes 5 --seed "$seed" --noise 0.1 \
      --out "$WORK/goals-$s-s$seed" --json > "$WORK/goals-$s-s$seed.json" &
  done
  wait
  .venv/bin/python -c "from vls.evaluation.dynaguide import train_dynamics; \
train_dynamics('$WORK/demos-$s-s25,$WORK/demos-$s-s75', '$WORK/goals-$s-s20,$WORK/goals-$s-s70', \
'$DEST/$suite-dynamics', steps=3000, suite='$suite', progress=False)"
  for kind in $KINDS; do
    mkdir -p "$DEST/$suite-$kind"
    cp "$WORK/$suite-$kind/model.safetensors" "$WORK/$suite-$kind/config.json" \
      "$WORK/$suite-$kind/train_log.json" "$DEST/$suite-$kind/"
  done
done
