# Sourced by the cpu-*.sh studies.

# pin CORE CMD...: runs CMD on that core alone, one torch thread
pin() { OMP_NUM_THREADS=1 taskset -c "$1" "${@:2}"; }

# study_inputs ENV: sets data (the env's `--preset cpu` dataset, seed 0), other (1000 samples of
# seed 1, which the probes also score) and minutes (the training budget: door 28, push, mug 45).
study_inputs() {
  data=$($NERFRL collect "$1" --preset cpu --seed 0)
  other=$($NERFRL collect "$1" --n 1000 --seed 1)
  if [ "$1" = door ]; then minutes=28; else minutes=45; fi
}

# run_lanes QUEUE NAME: runs the `nerfrl ppo` argument lines of
# the file QUEUE (`--preset cpu` added) in two lanes, each pinned to one core, each taking the
# next line when its run ends; prints the runs' ids (lane 0's, then lane 1's). Logs go to
# /tmp/nerfrl-NAME-CORE-SECONDS.log.
run_lanes() {
  local queue=$1 name=$2
  take() { flock "$queue" bash -c 'head -n 1 "$0"; sed -i 1d "$0"' "$queue"; }
  lane() {  # core $1 runs the queue's next run until the queue is empty
    while run=$(take) && [ -n "$run" ]; do
      # shellcheck disable=SC2086
      pin "$1" $NERFRL ppo $run --preset cpu 2> "/tmp/nerfrl-$name-$1-$SECONDS.log"
    done
  }
  lane 0 > "$queue.0" & lane 1 > "$queue.1" &
  wait
  cat "$queue.0" "$queue.1"
}
