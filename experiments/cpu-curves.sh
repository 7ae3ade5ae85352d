#!/usr/bin/env bash
# Learning curves on a 2-core CPU machine (issue: RL on frozen representations, "shown, not
# assumed"): per environment, PPO on expert keypoints, PPO on a frozen NeRF-RL comp.+image
# encoder, and the random-policy line, at budgets that fit this session. Each stage is reused
# when the store already has it, so rerunning this script only computes what is missing.
#   [NERF_STEPS=.. KP_STEPS=.. EPOCHS=..] experiments/cpu-curves.sh [ENV...]   (default: push door mug)
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
NERF_STEPS=${NERF_STEPS:-100000}
KP_STEPS=${KP_STEPS:-200000}
for env in "${@:-push door mug}"; do
  for e in $env; do
    data=$($NERFRL collect "$e" --n 1000)
    pre=$($NERFRL pretrain --data "$data" --encoder image --decoder comp-nerf --epochs "${EPOCHS:-4}" \
          --rays 256 --samples 24)
    enc=$($NERFRL freeze --from "$pre")
    nerf=$($NERFRL ppo --encoder "$enc" --preset paper --steps "$NERF_STEPS" --eval-every $((NERF_STEPS / 8)))
    kp=$($NERFRL ppo --env "$e" --state keypoints --preset paper --steps "$KP_STEPS" \
         --eval-every $((KP_STEPS / 8)))
    rnd=$($NERFRL ppo --env "$e" --state random --preset paper --steps "$KP_STEPS" \
          --eval-every $((KP_STEPS / 8)))
    $NERFRL compare "$nerf" "$kp" "$rnd" --out "docs/results/$e"
  done
done
