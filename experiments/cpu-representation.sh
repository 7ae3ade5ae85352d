#!/usr/bin/env bash
# Does NeRF supervision learn the scene on a 2-core CPU? Per environment: NeRF-RL comp.+image
# with `--preset cpu`, beside two controls trained on the same data: the compositional conv.
# autoencoder for the same steps (about the same core-minutes here), and the untrained encoder (`--epochs 0`). Each is
# frozen with its probes also scored on a dataset collected with another seed. The two trainings
# run side by side, each pinned to one core. Everything already in the store is reused.
# Both train for the preset's step budget (`nerfrl pretrain --preset cpu --show-config`).
#   experiments/cpu-representation.sh [ENV...]   (default: door)
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
# shellcheck source=experiments/study.sh
. "$(dirname "$0")/study.sh"
for env in ${@:-door}; do
  study_inputs "$env"
  common=(--data "$data" --encoder image --preset cpu)
  pin 0 $NERFRL pretrain "${common[@]}" --decoder comp-nerf > "/tmp/nerfrl-$env-nerf" &
  pin 1 $NERFRL pretrain "${common[@]}" --decoder comp-conv > "/tmp/nerfrl-$env-conv" &
  wait
  untrained=$($NERFRL pretrain "${common[@]}" --decoder comp-nerf --epochs 0)
  ids=("$(cat "/tmp/nerfrl-$env-nerf")" "$(cat "/tmp/nerfrl-$env-conv")" "$untrained")
  for pre in "${ids[@]}"; do
    $NERFRL freeze --from "$pre" --probe-data "$other" > /dev/null
  done
  "$(dirname "$NERFRL")/python" experiments/representation_table.py --out "docs/results/$env" \
    --probe "$other" "${ids[@]}"
done
