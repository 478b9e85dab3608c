#!/usr/bin/env bash
# A LeRobot user's path, end to end (issue 22): the tabletop play demonstrations recorded as a
# LeRobotDataset (`vls collect --format lerobot`), a DiffusionPolicy trained on it by LeRobot's own
# trainer (`lerobot-train`, state-based: observation.state = tcp xyz + gripper,
# observation.environment_state = the scene), then steered by `vls eval --policy lerobot:PATH`.
# Usage: bash benchmarks/lerobot_tabletop.sh [WORK_DIR]    (in .venv-lerobot: `make lerobot`)
# Demonstrations: the bundled play policy's (benchmarks/train_bundled.sh: 120 per task, expert
# noise 0.1, seeds 0-119). Evaluation: test seeds from 2000, as the other tables; the steered
# methods' keypoints grounded from the RGB-D views (the protocol's default).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv-lerobot/bin
WORK=${1:-runs/lerobot-tabletop}
STEPS=${STEPS:-6000}
EPISODES=${EPISODES:-3}
WORKERS=${WORKERS:-2}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
mkdir -p "$WORK"
$BIN/vls collect --suite tabletop --tasks all --episodes 120 --seed 0 --noise 0.1 \
  --format lerobot --out "$WORK/dataset" --json > "$WORK/collect.json"
# LeRobot's DiffusionPolicy at a CPU size (4.4M parameters; its default U-Net is 263M), DDIM with
# 10 steps so that the steered sampler's 40 denoiser calls per chunk stay affordable
[ -f "$WORK/train/checkpoints/last/pretrained_model/model.safetensors" ] || \
  $BIN/lerobot-train --dataset.repo_id=vls/tabletop --dataset.root="$WORK/dataset" \
    --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false \
    --policy.down_dims='[64,128,256]' --policy.diffusion_step_embed_dim=64 \
    --policy.noise_scheduler_type=DDIM --policy.num_inference_steps=10 \
    --output_dir="$WORK/train" --steps="$STEPS" --batch_size=64 --num_workers=0 \
    --log_freq=500 --save_freq="$STEPS" --trackio.enable=false --seed=0 > "$WORK/train.log" 2>&1
POLICY="lerobot:$WORK/train/checkpoints/last/pretrained_model"
$BIN/vls eval --suite tabletop --tasks all --ood none --methods base --episodes "$EPISODES" \
  --seed 2000 --policy "$POLICY" --workers "$WORKERS" --out "$WORK/eval-none" --json \
  > "$WORK/eval-none.json"
$BIN/vls eval --suite tabletop --tasks all --ood position --methods base,no-prior,vls \
  --episodes "$EPISODES" --seed 2000 --policy "$POLICY" --workers "$WORKERS" \
  --keypoints grounding --out "$WORK/eval-position" --json > "$WORK/eval-position.json"
# the report (figures: the plot extra) from the main venv, `make demo` / `make test` build it
.venv/bin/vls report "$WORK/eval-none"
.venv/bin/vls report "$WORK/eval-position"
