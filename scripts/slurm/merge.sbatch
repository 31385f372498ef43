#!/usr/bin/env bash
# Join the shards of a sweep once the array is done (submit.sh makes it depend on the array
# with afterany, so it runs even when a task failed):
#
#   sbatch --dependency=afterany:<array job id> scripts/slurm/merge.sbatch OUT
#
# writes OUT/merged (results.csv as the unsharded sweep writes it, summary.csv, plan.toml,
# the report). With shards missing it fails (exit 2) naming the missing runs and their shards:
# re-run those tasks, then this again.
#SBATCH --job-name=smc-sweep-merge
#SBATCH --output=smc-sweep-merge-%j.out
set -euo pipefail
out=${1:?usage: sbatch merge.sbatch OUT}
bin=${SMC_SERVO:-$(command -v smc-servo || true)}
if [ -z "$bin" ] || [ ! -x "$bin" ]; then
  echo "merge.sbatch: no smc-servo binary (${bin:-not on the PATH}): set SMC_SERVO" >&2
  exit 2
fi
shards=("$out"/shard-*/)
[ -d "${shards[0]}" ] || { echo "merge.sbatch: no shard folders in $out (did every task fail? see $out/logs)" >&2; exit 2; }
exec "$bin" sweep merge "${shards[@]}" --out "$out/merged" --force
