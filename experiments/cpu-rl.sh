#!/usr/bin/env bash
# RL on the encoders of the representation study (experiments/cpu-representation.sh, which this
# reruns, reusing the store): PPO (`--preset cpu`: 300k steps, 30 test rollouts every 30k, latents
# standardised by the dataset statistics) on NeRF-RL comp.+image, then
# the controls for CONTROL_STEPS: the untrained encoder and the comp. conv. autoencoder trained
# for the same steps (both standardised: their latents vary 15-30x less than the NeRF's), and
# the NeRF unstandardised, then expert keypoints and random actions as reference lines. Two
# lanes, each pinned to one core, take runs from one queue in that order; finished runs are
# reused, so a rerun only adds what is missing. Then `nerfrl compare` writes the figure and the
# IQM table to docs/results/ENV/rl.
#   [SEEDS="0 1 2"] [CONTROL_SEEDS="0 1"] [CONTROL_STEPS=120000] experiments/cpu-rl.sh [ENV]
# NERF, CONV or UNTRAINED=<freeze id> use that frozen encoder instead of (re)building it.
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
# shellcheck source=experiments/study.sh
. "$(dirname "$0")/study.sh"
env=${1:-door}
study_inputs "$env"
common=(--data "$data" --encoder image --preset cpu)
freeze() { $NERFRL freeze --from "$($NERFRL pretrain "${common[@]}" "$@")" --probe-data "$other"; }
nerf=${NERF:-$(freeze --decoder comp-nerf)}
conv=${CONV:-$(freeze --decoder comp-conv)}
untrained=${UNTRAINED:-$(freeze --decoder comp-nerf --epochs 0)}
runs=()
for s in ${SEEDS:-0 1 2}; do runs+=("--encoder $nerf --normalize --seed $s"); done
control=(--steps "${CONTROL_STEPS:-120000}")
for s in ${CONTROL_SEEDS:-0 1}; do
  runs+=("--encoder $untrained --normalize --seed $s ${control[*]}"
         "--encoder $conv --normalize --seed $s ${control[*]}"
         "--encoder $nerf --no-normalize --seed $s ${control[*]}")
done
single=$([ "$env" = push ] && echo --single-shape || true)  # push keypoints: one shape, as the paper
runs+=("--state keypoints --env $env $single" "--state random --env $env")  # the reference lines
queue=$(mktemp)
printf '%s\n' "${runs[@]}" > "$queue"
mapfile -t ids < <(run_lanes "$queue" "rl-$env")
mkdir -p "docs/results/$env/rl"
$NERFRL compare "${ids[@]}" --preset cpu --out "docs/results/$env/rl"
