#!/usr/bin/env bash
# One shard of a sweep per array task:
#
#   sbatch --array=1-N scripts/slurm/sweep.sbatch PLAN.toml OUT
#
# Task I runs `smc-servo sweep PLAN.toml --shard I/N` into OUT/shard-I, on the CPUs Slurm gave
# it. Then `sbatch --dependency=afterok:<array job id> scripts/slurm/merge.sbatch OUT` joins the
# shards (scripts/slurm/submit.sh does both). The binary is $SMC_SERVO, else `smc-servo` on
# the PATH; sbatch passes the environment on.
#SBATCH --job-name=smc-sweep
#SBATCH --cpus-per-task=1
#SBATCH --output=smc-sweep-%A_%a.out
set -euo pipefail
plan=${1:?usage: sbatch --array=1-N sweep.sbatch PLAN.toml OUT}
out=${2:?usage: sbatch --array=1-N sweep.sbatch PLAN.toml OUT}
: "${SLURM_ARRAY_TASK_ID:?run this as an array job: sbatch --array=1-N ...}"
mkdir -p "$out"
exec "${SMC_SERVO:-smc-servo}" sweep "$plan" \
  --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}" \
  --out "$out/shard-$SLURM_ARRAY_TASK_ID" --force
