#!/usr/bin/env bash
# Evaluate the bundled base policies, unsteered, in and out of distribution (issue 5 numbers).
# Seeds start at 1000 (the demonstrations used 0..49). Output: one JSON object per line.
set -euo pipefail
cd "$(dirname "$0")/.."
VLS=.venv/bin/vls
EPISODES=${EPISODES:-20}
for ood in none position; do
  echo "{\"suite\": \"metaworld\", \"ood\": \"$ood\", \"policy\": \"metaworld-<task>-diffusion\", \"result\": $(
    $VLS rollout --suite metaworld --tasks all --episodes "$EPISODES" --ood "$ood" --seed 1000 --json)}"
  for kind in diffusion flow; do
    echo "{\"suite\": \"tabletop\", \"ood\": \"$ood\", \"policy\": \"tabletop-play-$kind\", \"result\": $(
      $VLS rollout --suite tabletop --tasks all --episodes "${PLAY_EPISODES:-4}" --ood "$ood" \
        --seed 1000 --policy "tabletop-play-$kind" --json)}"
  done
done
