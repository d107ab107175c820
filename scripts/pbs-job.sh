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
# shellcheck source=scripts/job-common.sh
source scripts/job-common.sh

start_run
( sleep $(( walltime > margin ? walltime - margin : 1 )); kill -USR1 $$ 2>/dev/null ) &
timer=$!
wait_run
kill "$timer" 2>/dev/null
finish_job qsub -v CASE="$case_file",OUT="$out" "$0"
