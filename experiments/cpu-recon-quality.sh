#!/usr/bin/env bash
# The paper's reconstruction-quality study (its appendix) at CPU scale: PPO (`--preset cpu`,
# standardised latents) from one NeRF-RL comp.+image encoder frozen at three points of its
# pretraining curve: untrained (`--epochs 0`: the same architecture and seed before its first
# step), after its first epoch, and at its last checkpoint. The encoder is the representation
# study's (experiments/cpu-representation.sh: the preset's step budget), reused
# from the store; each frozen point's probes are also scored on another seed's data, so its
# representation report stands beside its curve. Two lanes, each pinned to one core, take the
# runs from one queue; finished runs are reused. Then `nerfrl compare` writes the figure and the
# IQM table to docs/results/ENV/recon-quality.
#   [SEEDS="0 1"] [STEPS=61440] [PRETRAIN=<pretrain id>] experiments/cpu-recon-quality.sh [ENV]
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
# shellcheck source=experiments/study.sh
. "$(dirname "$0")/study.sh"
env=${1:-door}
study_inputs "$env"
common=(--data "$data" --encoder image --decoder comp-nerf --preset cpu)
pretrain=${PRETRAIN:-$($NERFRL pretrain "${common[@]}")}
untrained=$($NERFRL pretrain "${common[@]}" --epochs 0)
frozen=("$($NERFRL freeze --from "$untrained" --probe-data "$other")"
        "$($NERFRL freeze --from "$pretrain" --checkpoint 1 --probe-data "$other")"
        "$($NERFRL freeze --from "$pretrain" --checkpoint last --probe-data "$other")")
queue=$(mktemp)
for s in ${SEEDS:-0 1}; do
  for f in "${frozen[@]}"; do
    echo "--encoder $f --normalize --seed $s --steps ${STEPS:-61440} --eval-every 15000"
  done
done > "$queue"
mapfile -t ids < <(run_lanes "$queue" "rq-$env")
mkdir -p "docs/results/$env/recon-quality"
$NERFRL compare "${ids[@]}" --preset cpu --out "docs/results/$env/recon-quality"
