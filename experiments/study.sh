# Sourced by the cpu-*.sh studies.

# pin CORE CMD...: runs CMD on that core alone, one torch thread
pin() { OMP_NUM_THREADS=1 taskset -c "$1" "${@:2}"; }

# study_inputs ENV: sets data (the env's `--preset cpu` dataset, seed 0) and other (1000 samples
# of seed 1, which the probes also score). Training budgets are the presets' step counts.
study_inputs() {
  data=$($NERFRL collect "$1" --preset cpu --seed 0)
  other=$($NERFRL collect "$1" --n 1000 --seed 1)
}

# pretrain_args ROW: the encoder and decoder flags of ROW, a method of the experiment files
# (comp+image, comp+field, global+image, conv-c, conv-g, curl, multi-curl)
pretrain_args() {
  "$(dirname "$NERFRL")/python" -c 'import sys; from nerfrl.names import METHODS
m = METHODS.get(sys.argv[1])
if m is None or m.encoder is None:
    sys.exit(f"unknown row {sys.argv[1]!r}; valid: " + " ".join(k for k, v in METHODS.items() if v.encoder))
print(f"--encoder {m.encoder} --decoder {m.decoder}")' "$1"
}

# run_lanes QUEUE NAME [CMD]: runs the argument lines of the file QUEUE as `nerfrl CMD LINE
# --preset cpu` (CMD: ppo) in one lane per core of LANES (default "0 1"), each pinned to its
# core, each taking the next line when its run ends; prints the runs' ids (lane by lane).
# Logs go to /tmp/nerfrl-NAME-CORE-SECONDS.log.
run_lanes() {
  local queue=$1 name=$2 cmd=${3:-ppo} lanes=${LANES:-0 1}
  take() { flock "$queue" bash -c 'head -n 1 "$0"; sed -i 1d "$0"' "$queue"; }
  lane() {  # core $1 runs the queue's next run until the queue is empty
    while run=$(take) && [ -n "$run" ]; do
      # shellcheck disable=SC2086
      pin "$1" $NERFRL $cmd $run --preset cpu 2> "/tmp/nerfrl-$name-$1-$SECONDS.log"
    done
  }
  for core in $lanes; do lane "$core" > "$queue.$core" & done
  wait
  for core in $lanes; do cat "$queue.$core"; done
}

# representation_rows OUT PROBE PRETRAIN_ID...: OUT/representation.md with these pretrains'
# rows, the rows of the table already there for encoders not measured now kept (figures too)
representation_rows() {
  local out=$1 probe=$2 tmp; tmp=$(mktemp)
  "$(dirname "$NERFRL")/python" experiments/representation_table.py --out "$out" \
    --probe "$probe" "${@:3}" --keep "$out/representation.md" > "$tmp"
  mv "$tmp" "$out/representation.md"
}

# pool_runs OUT [--at-steps S]... PPO_ID...: compare the runs into OUT, keep their curves as
# OUT/runs/DATE.csv, then draw OUT's figures and tables from every OUT/runs/*.csv (the runs of
# earlier machines, whose stores are gone, too) and OUT/table.md (one row per method, its
# representation beside its success); sets this_runs to the file of this call's curves
pool_runs() {
  local out=$1 at=() ; shift
  while [ "${1:-}" = --at-steps ]; do at+=("$1" "$2"); shift 2; done
  $NERFRL compare "$@" --preset cpu "${at[@]}" --out "$out"
  mkdir -p "$out/runs"
  this_runs="$out/runs/$(date +%F-%H%M).csv"
  cp "$out/runs.csv" "$this_runs"
  "$(dirname "$NERFRL")/python" experiments/pool_runs.py --out "$out" "${at[@]}" "$out"/runs/*.csv
  "$(dirname "$NERFRL")/python" experiments/results_table.py "$out" "${at[@]}" > "$out/table.md"
}
