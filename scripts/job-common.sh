# Shared part of scripts/slurm-job.sh and scripts/pbs-job.sh: start the
# run (continuing from the output directory's newest checkpoint, if any),
# wait for it through the walltime signal, and log how it ended. Sourced
# by the batch scripts; expects job, case_file, out, biofilm and launch.

# Start `$launch $biofilm run` in the background (its pid in $run) and pass
# SIGUSR1/SIGTERM, which reach this shell, on to it: the run finishes its
# step, writes a checkpoint and exits with 75.
start_run() {
  mkdir -p "$out"
  restart=()
  if [[ -f $out/checkpoint.latest ]]; then
    restart=(--restart "$out/$(cat "$out/checkpoint.latest")")
  fi
  echo "job $job: $launch $biofilm run $case_file -o $out ${restart[*]}" >>"$out/job-$job.log"
  # shellcheck disable=SC2086  # the launcher may carry its own options
  $launch "$biofilm" run "$case_file" -o "$out" "${restart[@]}" >>"$out/job-$job.log" 2>&1 &
  run=$!
  # srun and mpirun both forward SIGUSR1 to every rank.
  trap 'echo "job $job: walltime near, asking the run to checkpoint" >>"$out/job-$job.log"; kill -USR1 $run 2>/dev/null' USR1 TERM
}

# Wait for the run; its exit code in $rc.
wait_run() {
  rc=0
  while true; do
    wait "$run"; rc=$?
    # A trapped signal interrupts `wait` (status > 128) while the run goes on.
    kill -0 "$run" 2>/dev/null || break
  done
}

# Log the outcome; after a checkpoint (exit 75) run the resubmission
# command given as arguments. Exits with the run's code.
finish_job() {
  case $rc in
    0) echo "job $job: finished" >>"$out/job-$job.log" ;;
    75)
      echo "job $job: checkpointed; submitting the next job" >>"$out/job-$job.log"
      "$@" >>"$out/job-$job.log" 2>&1 || rc=1
      ;;
    *) echo "job $job: the run failed (exit $rc); not resubmitting" >>"$out/job-$job.log" ;;
  esac
  exit "$rc"
}
