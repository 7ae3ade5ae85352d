#!/usr/bin/env bash
# Learning curves on a 2-core CPU machine (issue: RL on frozen representations, "shown, not
# assumed"): per environment, PPO on expert keypoints, PPO on a frozen NeRF-RL comp.+image
# encoder, and the random-policy line, at budgets that fit this session. Each stage is reused
# when the store already has it, so rerunning this script only computes what is missing.
# Push's reward depends on the box colour, which keypoints do not carry: as in the paper, its
# keypoint baseline (and a random line beside it) runs on the single-shape variant, drawn in
# its own figure (curves_push-single.png).
#   [NERF_STEPS=.. NERF_SEEDS="0 1" KP_STEPS=.. EPOCHS=..] experiments/cpu-curves.sh [ENV...]
#   (default: push door mug; NERF_SEEDS are the comp.+image runs' seeds, default 0)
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
    runs=()
    for seed in ${NERF_SEEDS:-0}; do
      runs+=("$($NERFRL ppo --encoder "$enc" --preset paper --steps "$NERF_STEPS" \
                --eval-every $((NERF_STEPS / 8)) --seed "$seed")")
    done
    state=(--preset paper --steps "$KP_STEPS" --eval-every $((KP_STEPS / 8)))
    runs+=("$($NERFRL ppo --env "$e" --state random "${state[@]}")")
    if [ "$e" = push ]; then
      runs+=("$($NERFRL ppo --env "$e" --state keypoints --single-shape "${state[@]}")")
      runs+=("$($NERFRL ppo --env "$e" --state random --single-shape "${state[@]}")")
    else
      runs+=("$($NERFRL ppo --env "$e" --state keypoints "${state[@]}")")
    fi
    $NERFRL compare "${runs[@]}" --out "docs/results/$e"
  done
done
