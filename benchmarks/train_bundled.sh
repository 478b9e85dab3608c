#!/usr/bin/env bash
# The recipe for the bundled base policies in src/vls/checkpoints/ (issue 5).
# Demonstrations: scripted experts with Gaussian action noise 0.1, seeds 0..N-1.
# Usage: bash benchmarks/train_bundled.sh [WORK_DIR]   (about 30 minutes on 2 CPU cores)
set -euo pipefail
cd "$(dirname "$0")/.."
VLS=.venv/bin/vls
VLS_PY=.venv/bin/python
WORK=${1:-runs/bundled}
DEST=src/vls/checkpoints
MW_TASKS="button-press drawer-open door-open window-open reach push pick-place"
mkdir -p "$WORK" "$DEST"

bundle() {  # copy a finished run without its optimizer state
  mkdir -p "$DEST/$2"
  cp "$1/model.safetensors" "$1/config.json" "$1/train_log.json" "$DEST/$2/"
}

for task in $MW_TASKS; do
  episodes=50; steps=1500; hold=0
  if [ "$task" = push ]; then episodes=100; steps=3000; fi  # 50 / 1500 gave 11/20 in distribution
  if [ "$task" = reach ]; then hold=20; fi  # without: 15/20, the policy drifted off the goal
  $VLS collect --suite metaworld --tasks "$task" --episodes "$episodes" --seed 0 --noise 0.1 \
    --hold "$hold" --out "$WORK/demos-metaworld-$task" --json
  $VLS train --data "$WORK/demos-metaworld-$task" --policy diffusion --preset small \
    --steps "$steps" --seed 0 --ema-power 0 --out "$WORK/metaworld-$task-diffusion" \
    --json > /dev/null  # trained before weight averaging existed; with EMA: push 11/20, reach 15/20
  bundle "$WORK/metaworld-$task-diffusion" "metaworld-$task-diffusion"
done

$VLS collect --suite tabletop --tasks all --episodes 30 --seed 0 --noise 0.1 \
  --out "$WORK/demos-tabletop" --json
# diffusion: 16000 steps with weight averaging (about 25 min alone on 2 cores); flow: the first
# 3000-step run, without weight averaging (not yet retrained)
$VLS train --data "$WORK/demos-tabletop" --policy diffusion --preset small --steps 16000 \
  --seed 0 --out "$WORK/tabletop-play-diffusion" --json > /dev/null
bundle "$WORK/tabletop-play-diffusion" tabletop-play-diffusion
$VLS train --data "$WORK/demos-tabletop" --policy flow --preset small --steps 3000 --ema-power 0 \
  --seed 0 --out "$WORK/tabletop-play-flow" --json > /dev/null
bundle "$WORK/tabletop-play-flow" tabletop-play-flow

# The DynaGuide baseline's dynamics model, on the same play demonstrations (25 s)
$VLS_PY -c "from vls.evaluation.dynaguide import train_dynamics; \
train_dynamics('$WORK/demos-tabletop', '$DEST/tabletop-dynamics', steps=3000, progress=False)"
