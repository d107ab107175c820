#!/usr/bin/env bash
# PBS/Torque batch script for a biofilm run that outlives its walltime.
# PBS sends SIGTERM only seconds before the kill, so this script keeps its
# own timer: BIOFILM_MARGIN seconds (default 300) before the walltime it
# asks the run to checkpoint (SIGUSR1); the run exits with 75 and the
# script submits itself again to continue (same output directory).
#
#   qsub -v CASE=cases/finger-deformable.toml scripts/pbs-job.sh
#   qsub -v CASE=...,OUT=results/my-run scripts/pbs-job.sh
#
# BIOFILM (binary), BIOFILM_LAUNCH (default mpirun) and BIOFILM_WALLTIME
# (seconds; default from the -l walltime below) can be overridden.
#PBS -N biofilm
#PBS -l select=1:ncpus=4:mpiprocs=4
#PBS -l walltime=24:00:00
#PBS -j oe
set -uo pipefail
cd "${PBS_O_WORKDIR:-.}"

case_file=${CASE:?qsub -v CASE=path/to/case.toml scripts/pbs-job.sh}
job=${PBS_JOBID:-local}
job=${job%%.*}
out=${OUT:-results/$(basename "$case_file" .toml)-$job}
biofilm=${BIOFILM:-target/release/biofilm}
launch=${BIOFILM_LAUNCH:-mpirun}
walltime=${BIOFILM_WALLTIME:-86400}
margin=${BIOFILM_MARGIN:-300}
mkdir -p "$out"

restart=()
if [[ -f $out/checkpoint.latest ]]; then
  restart=(--restart "$out/$(cat "$out/checkpoint.latest")")
fi

echo "job $job: $launch $biofilm run $case_file -o $out ${restart[*]}" >>"$out/job-$job.log"
# shellcheck disable=SC2086
$launch "$biofilm" run "$case_file" -o "$out" "${restart[@]}" >>"$out/job-$job.log" 2>&1 &
run=$!
warn() { echo "job $job: walltime near, asking the run to checkpoint" >>"$out/job-$job.log"; kill -USR1 "$run" 2>/dev/null; }
trap warn USR1 TERM
( sleep $(( walltime > margin ? walltime - margin : 1 )); kill -USR1 $$ 2>/dev/null ) &
timer=$!
rc=0
while true; do
  wait "$run"; rc=$?
  kill -0 "$run" 2>/dev/null || break
done
kill "$timer" 2>/dev/null

case $rc in
  0) echo "job $job: finished" >>"$out/job-$job.log" ;;
  75)
    echo "job $job: checkpointed; submitting the next job" >>"$out/job-$job.log"
    qsub -v CASE="$case_file",OUT="$out" "$0" >>"$out/job-$job.log" 2>&1 || rc=1
    ;;
  *) echo "job $job: the run failed (exit $rc); not resubmitting" >>"$out/job-$job.log" ;;
esac
exit "$rc"
