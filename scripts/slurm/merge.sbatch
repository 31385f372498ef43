#!/usr/bin/env bash
# Join the shards of a sweep once the array is done:
#
#   sbatch --dependency=afterok:<array job id> scripts/slurm/merge.sbatch OUT
#
# writes OUT/merged (results.csv as the unsharded sweep writes it, summary.csv, plan.toml).
#SBATCH --job-name=smc-sweep-merge
#SBATCH --output=smc-sweep-merge-%j.out
set -euo pipefail
out=${1:?usage: sbatch merge.sbatch OUT}
exec "${SMC_SERVO:-smc-servo}" sweep merge "$out"/shard-* --out "$out/merged" --force
