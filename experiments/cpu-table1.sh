#!/usr/bin/env bash
# Table 1 of the paper at CPU scale on ENV: every learned row trained on the same data for the
# same step budget (the `cpu` preset's: a conv. step costs about a NeRF step here, so equal steps
# are equal core-minutes), beside the untrained encoder; each frozen with its probes also scored
# on another seed's data; then PPO (`--preset cpu`, standardised latents) on each, expert
# keypoints and random actions, SEEDS seeds each to STEPS. Pretrainings and PPO runs go through
# lanes pinned to one core each; everything in the store is reused, so rerunning resumes.
# Writes OUT (default docs/results/ENV/table1/; door's 300k study is table1/300k/):
# representation.md (+ figures), this store's curves as runs/DATE.csv, the figure and tables of
# every runs/*.csv (earlier machines' runs too), the figure of this call's rows alone (widthW/:
# the paper's figure at this width), and mask-perturbation.md (every encoder run of STEPS in the
# store, evaluated with perturbed masks; the seeds this store does not hold kept).
# CNN_WIDTH: the image encoder's convnet width (the `cpu` preset's 8; the door table also holds 32).
#   [ROWS="comp+image conv-c ..."] [SEEDS="0 1 2"] [STEPS=300000] [EVAL_EVERY=30000]
#   [CNN_WIDTH=8] [LANES="0 1"] [OUT=docs/results/ENV/table1] experiments/cpu-table1.sh [ENV]
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
# shellcheck source=experiments/study.sh
. "$(dirname "$0")/study.sh"
env=${1:-door}
out=${OUT:-docs/results/$env/table1}
study_inputs "$env"
rows=${ROWS:-comp+image comp+field global+image conv-c conv-g curl multi-curl}
queue=$(mktemp)
width="--cnn-width ${CNN_WIDTH:-8}"
# Multi-CURL's pairs are the perturbed views (CURL's budget of equal core-minutes is the preset's)
for r in $rows; do
  a=$(pretrain_args "$r") d=$data
  [ "$r" = multi-curl ] && d=$($NERFRL collect "$env" --preset cpu --seed 0 --perturbed-views)
  echo "--data $d $a $width"
done > "$queue"
echo "--data $data --encoder image --decoder comp-nerf --epochs 0 $width" >> "$queue"  # untrained
mapfile -t pretrains < <(run_lanes "$queue" "t1-pre-$env" pretrain)
frozen=()
for pre in "${pretrains[@]}"; do
  frozen+=("$($NERFRL freeze --from "$pre" --probe-data "$other")")
done
mkdir -p "$out"
representation_rows "$out" "$other" "${pretrains[@]}"
steps=(--steps "${STEPS:-300000}" --eval-every "${EVAL_EVERY:-30000}")
for s in ${SEEDS:-0 1 2}; do
  for f in "${frozen[@]}"; do echo "--encoder $f --normalize --seed $s ${steps[*]}"; done
  echo "--state keypoints --env $env --seed $s ${steps[*]}"
done > "$queue"
echo "--state random --env $env ${steps[*]}" >> "$queue"
mapfile -t ids < <(run_lanes "$queue" "t1-rl-$env")
at=(--at-steps 61440 --at-steps 122880 --at-steps 300000)
pool_runs "$out" "${at[@]}" "${ids[@]}"
py="$(dirname "$NERFRL")/python"
# the paper's figure at this width: this call's rows, their seeds from every runs/*.csv
"$py" experiments/pool_runs.py --out "$out/width${CNN_WIDTH:-8}" "${at[@]}" \
  --methods-of "$this_runs" "$out"/runs/*.csv
# the mask-perturbation appendix: each encoder run's best checkpoint without, with low and high
"$py" experiments/mask_table.py --queue "${ids[@]}" > "$queue"
run_lanes "$queue" "t1-eval-$env" eval > /dev/null
tmp=$(mktemp)
"$py" experiments/mask_table.py --env "$env" --steps "${STEPS:-300000}" \
  --keep "$out/mask-perturbation.md" > "$tmp"
mv "$tmp" "$out/mask-perturbation.md"
