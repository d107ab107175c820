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
# SLURM runs a copy of this script: the shared part is found from the
# directory the job was submitted from (the repository root).
common=$(dirname "$0")/job-common.sh
[[ -f $common ]] || common=scripts/job-common.sh
# shellcheck source=scripts/job-common.sh
source "$common"

start_run
wait_run
finish_job sbatch --dependency=afterany:"$job" "$0" "$case_file" "$out"
