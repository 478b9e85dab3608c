#!/usr/bin/env bash
# The recipe for the bundled base policies in src/vls/checkpoints/ (issue 5).
# Demonstrations: scripted experts with Gaussian action noise 0.1, seeds 0..N-1.
# Usage: bash benchmarks/train_bundled.sh [WORK_DIR]   (about 1.5 hours on 2 CPU cores)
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
  episodes=50; steps=1500; hold=0; extra=()
  # push: 50 / 1500 gave 11/20 in distribution, 100 / 3000 14/20; 200 demonstrations and an MLP
  # on the observation before FiLM (the grasp needs the hand-puck offset, which one linear FiLM
  # layer per block reads poorly)
  if [ "$task" = push ]; then episodes=200; steps=3000; extra=(--obs-hidden 256,128); fi
  if [ "$task" = reach ]; then hold=20; fi  # without: 15/20, the policy drifted off the goal
  $VLS collect --suite metaworld --tasks "$task" --episodes "$episodes" --seed 0 --noise 0.1 \
    --hold "$hold" --out "$WORK/demos-metaworld-$task" --json
  # DynaGuide's goal demonstrations (issue 21): 20 held-out ones per task, seeds 5000..5019
  $VLS collect --suite metaworld --tasks "$task" --episodes 20 --seed 5000 --noise 0.1 \
    --hold "$hold" --out "$WORK/goals-metaworld-$task" --json
  $VLS train --data "$WORK/demos-metaworld-$task" --policy diffusion --preset small \
    --steps "$steps" --seed 0 --ema-power 0 "${extra[@]}" --out "$WORK/metaworld-$task-diffusion" \
    --json > /dev/null  # trained before weight averaging existed; with EMA: push 11/20, reach 15/20
  bundle "$WORK/metaworld-$task-diffusion" "metaworld-$task-diffusion"
done
# Meta-World's DynaGuide model (issue 21; about 4 minutes on one core): one model over the seven
# tasks' training demonstrations (the task policies' own data: 50 each, push 200), goals from the
# 20 held-out ones per task; the tabletop model's recipe. The folders in alphabetical order, as
# the bundled model read them from one folder (the validation split follows the order).
mw_list() { echo $MW_TASKS | tr ' ' '\n' | sort | sed "s|^|$WORK/$1-|" | paste -sd, -; }
OMP_NUM_THREADS=1 $VLS_PY -c "from vls.evaluation.dynaguide import train_dynamics; \
train_dynamics('$(mw_list demos-metaworld)', '$(mw_list goals-metaworld)', \
'$DEST/metaworld-dynamics', steps=3000, progress=False, suite='metaworld')"

$VLS collect --suite tabletop --tasks all --episodes 120 --seed 0 --noise 0.1 \
  --out "$WORK/demos-tabletop" --json
# 120 demonstrations per task and an MLP on the observation before FiLM: with 30 and FiLM on the
# raw state the diffusion play policy completed a task in 60 % of episodes after 16000 steps;
# with the MLP and 60 per task 76 % (8000 steps); 120 per task and 12000 steps 82 %.
# About 30 minutes each on one core (the two ran side by side).
for kind in diffusion flow; do
  $VLS train --data "$WORK/demos-tabletop" --policy "$kind" --preset small --steps 12000 \
    --obs-hidden 256,128 --seed 0 --out "$WORK/tabletop-play-$kind" --json > /dev/null
  bundle "$WORK/tabletop-play-$kind" "tabletop-play-$kind"
done

# The DynaGuide baseline's dynamics model (issue 21; about 90 s on one core): the same play data
# as the play policy (120 demonstrations per task, seeds 0..119), goal embeddings from 20 held-out
# demonstrations per task (seeds 5000..5019, apart from the evaluation seeds 1000..); 3000 steps,
# batch 512, noised chunks, dropout 0.2.
$VLS collect --suite tabletop --tasks all --episodes 20 --seed 5000 --noise 0.1 \
  --out "$WORK/goals-tabletop" --json
OMP_NUM_THREADS=1 $VLS_PY -c "from vls.evaluation.dynaguide import train_dynamics; \
train_dynamics('$WORK/demos-tabletop', '$WORK/goals-tabletop', '$DEST/tabletop-dynamics', \
steps=3000, progress=False)"
