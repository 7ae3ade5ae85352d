#!/usr/bin/env bash
# Does NeRF supervision learn the scene on a 2-core CPU? Per environment: NeRF-RL comp.+image
# with `--preset cpu`, beside two controls trained on the same data: the compositional conv.
# autoencoder for the same training minutes, and the untrained encoder (`--epochs 0`). Each is
# frozen with its probes also scored on a dataset collected with another seed. The two trainings
# run side by side, each pinned to one core. Everything already in the store is reused.
# Both train for the issue's budget (door 28 minutes, push and mug 45) unless MINUTES is set.
#   [MINUTES=N] experiments/cpu-representation.sh [ENV...]   (default: door)
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
# shellcheck source=experiments/study.sh
. "$(dirname "$0")/study.sh"
for env in ${@:-door}; do
  study_inputs "$env"
  minutes=${MINUTES:-$minutes}
  common=(--data "$data" --encoder image --preset cpu)
  pin 0 $NERFRL pretrain "${common[@]}" --decoder comp-nerf --epochs 1000 --minutes "$minutes" \
    > "/tmp/nerfrl-$env-nerf" &
  # the conv. decoder at the NeRF's lr 1e-3 collapses to a black image in 50 steps (its encoder
  # then stops changing); at the paper's 1e-4 it keeps learning
  pin 1 $NERFRL pretrain "${common[@]}" --decoder comp-conv --lr 1e-4 --warmup 0 --epochs 1000 \
    --minutes "$minutes" > "/tmp/nerfrl-$env-conv" &
  wait
  untrained=$($NERFRL pretrain "${common[@]}" --decoder comp-nerf --epochs 0)
  ids=("$(cat "/tmp/nerfrl-$env-nerf")" "$(cat "/tmp/nerfrl-$env-conv")" "$untrained")
  for pre in "${ids[@]}"; do
    $NERFRL freeze --from "$pre" --probe-data "$other" > /dev/null
  done
  "$(dirname "$NERFRL")/python" experiments/representation_table.py --out "docs/results/$env" \
    --probe "$other" "${ids[@]}"
done
