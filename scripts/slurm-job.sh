#!/usr/bin/env bash
# SLURM batch script for a biofilm run that outlives its walltime: shortly
# before the limit SLURM sends SIGUSR1 (--signal below), the run finishes
# its step, writes a checkpoint and exits with 75, and this script submits
# itself again to continue from that checkpoint (same output directory).
#
#   sbatch scripts/slurm-job.sh CASE.toml [OUTPUT_DIR]
#
# Output goes to OUTPUT_DIR (default results/<case>-<first job id>); each
# job's log is OUTPUT_DIR/job-<id>.log. Adjust the #SBATCH lines to your
# cluster. BIOFILM (binary) and BIOFILM_LAUNCH (launcher, default srun)
# can be overridden in the environment.
#SBATCH --job-name=biofilm
#SBATCH --ntasks=4
#SBATCH --time=24:00:00
#SBATCH --signal=B:USR1@300
#SBATCH --output=biofilm-%j.out
set -uo pipefail

case_file=${1:?usage: sbatch scripts/slurm-job.sh CASE.toml [OUTPUT_DIR]}
job=${SLURM_JOB_ID:-local}
out=${2:-results/$(basename "$case_file" .toml)-$job}
biofilm=${BIOFILM:-target/release/biofilm}
launch=${BIOFILM_LAUNCH:-srun}
mkdir -p "$out"

# Continue from the newest checkpoint of this output directory, if any.
restart=()
if [[ -f $out/checkpoint.latest ]]; then
  restart=(--restart "$out/$(cat "$out/checkpoint.latest")")
fi

echo "job $job: $launch $biofilm run $case_file -o $out ${restart[*]}" >>"$out/job-$job.log"
# shellcheck disable=SC2086  # the launcher may carry its own options
$launch "$biofilm" run "$case_file" -o "$out" "${restart[@]}" >>"$out/job-$job.log" 2>&1 &
run=$!
# The walltime warning reaches this shell; pass it on to the run (srun and
# mpirun both forward SIGUSR1 to every rank).
trap 'echo "job $job: walltime near, asking the run to checkpoint" >>"$out/job-$job.log"; kill -USR1 $run 2>/dev/null' USR1 TERM
rc=0
while true; do
  wait "$run"; rc=$?
  # A trapped signal interrupts `wait` (status > 128) while the run goes on.
  kill -0 "$run" 2>/dev/null || break
done

case $rc in
  0) echo "job $job: finished" >>"$out/job-$job.log" ;;
  75)
    echo "job $job: checkpointed; submitting the next job" >>"$out/job-$job.log"
    sbatch --dependency=afterany:"$job" "$0" "$case_file" "$out" >>"$out/job-$job.log" 2>&1 || rc=1
    ;;
  *) echo "job $job: the run failed (exit $rc); not resubmitting" >>"$out/job-$job.log" ;;
esac
exit "$rc"
