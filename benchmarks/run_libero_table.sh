#!/usr/bin/env bash
# LIBERO-PRO table (issue 19): libero-spatial under `position`, test seeds 2000-2019, frozen code
# cb2e13e (worktree), grounded keypoints, bundled libero-spatial-diffusion; base, no-prior, vls.
# Passes of 2, 5, 10, 20 episodes per task so a stopped run is balanced across tasks; resumable.
set -u
cd /work/main
export OMP_NUM_THREADS=1 PYTHONPATH=/work/bench-cb2e13e/src
for n in 2 5 10 20; do
  .venv/bin/python -m vls.cli eval --suite libero-spatial --tasks all --ood position \
    --methods base,no-prior,vls --episodes $n --seed 2000 --policy libero-spatial-diffusion \
    --keypoints grounding --workers 2 --out runs/tables/libero-spatial-position \
    --json > runs/tables/libero-spatial-position-$n.json 2> runs/tables/libero-spatial-position-$n.err
  echo "done libero $n $(date)" >> runs/tables/progress.txt
done
