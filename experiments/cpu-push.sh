#!/usr/bin/env bash
# Push at CPU scale: expert keypoints and object poses on the single-shape task (the paper's
# appendix: keypoints exist only there), SEEDS seeds each to STEPS, and the `cpu` encoders of ROWS
# (methods of the experiment files, multi-shape, beside the untrained encoder) with ENC_SEEDS
# seeds to ENC_STEPS; random actions on both variants. The sparse reward needs on the order of a million steps.
# Lanes pinned to one core each; everything in the store is reused, so rerunning resumes.
# Writes docs/results/push/table/: this store's curves as runs/DATE.csv, the figures and tables
# of every runs/*.csv (earlier machines' runs too), representation.md when ROWS is set.
#   [SEEDS="0 1 2"] [STEPS=1000000] [EVAL_EVERY=50000] [ROWS="comp+image global+image conv-c"]
#   [ENC_SEEDS="0 1"] [ENC_STEPS=1000000] [LANES="0 1"] experiments/cpu-push.sh
set -euo pipefail
NERFRL=${NERFRL:-.venv/bin/nerfrl}
# shellcheck source=experiments/study.sh
. "$(dirname "$0")/study.sh"
out="docs/results/push/table"
queue=$(mktemp)
mkdir -p "$out"
rows=${ROWS-comp+image global+image conv-c}
frozen=()
if [ -n "$rows" ]; then
  study_inputs push
  for r in $rows; do a=$(pretrain_args "$r"); echo "--data $data $a"; done > "$queue"
  echo "--data $data --encoder image --decoder comp-nerf --epochs 0" >> "$queue"  # untrained
  mapfile -t pretrains < <(run_lanes "$queue" "push-pre" pretrain)
  for pre in "${pretrains[@]}"; do
    frozen+=("$($NERFRL freeze --from "$pre" --probe-data "$other")")
  done
  representation_rows "$out" "$other" "${pretrains[@]}"
fi
every=(--eval-every "${EVAL_EVERY:-50000}")
single=(--env push --single-shape --steps "${STEPS:-1000000}" "${every[@]}")
for s in ${SEEDS:-0 1 2}; do
  echo "--state keypoints ${single[*]} --seed $s"
  echo "--state pose ${single[*]} --seed $s"
done > "$queue"
for s in ${ENC_SEEDS:-0 1}; do
  for f in "${frozen[@]}"; do
    echo "--encoder $f --normalize --seed $s --steps ${ENC_STEPS:-1000000} ${every[*]}"
  done
done >> "$queue"
echo "--state random ${single[*]}" >> "$queue"
echo "--state random --env push --steps ${ENC_STEPS:-1000000} ${every[*]}" >> "$queue"
mapfile -t ids < <(run_lanes "$queue" "push-rl")
pool_runs "$out" --at-steps 250000 --at-steps 500000 --at-steps 1000000 "${ids[@]}"
