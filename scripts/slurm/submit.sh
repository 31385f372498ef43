#!/usr/bin/env bash
# Submit a sweep to Slurm as an N-task job array and a merge job that waits for it:
#
#   scripts/slurm/submit.sh PLAN.toml OUT N [--wait]
#
# Prints the two job ids; with --wait, returns when the merge has finished (its exit status).
# The same pattern on Kubernetes: an indexed Job of N completions running
# `smc-servo sweep PLAN --shard $((JOB_COMPLETION_INDEX + 1))/N --out OUT/shard-...` on a shared
# volume, then a Job running `smc-servo sweep merge OUT/shard-* --out OUT/merged`.
set -euo pipefail
plan=${1:?usage: submit.sh PLAN.toml OUT N [--wait]}
out=${2:?usage: submit.sh PLAN.toml OUT N [--wait]}
n=${3:?usage: submit.sh PLAN.toml OUT N [--wait]}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
array=$(sbatch --parsable --array="1-$n" --chdir="$out" "$here/sweep.sbatch" "$plan" "$out")
wait=()
[ "${4:-}" = --wait ] && wait=(--wait)
echo "array job $array"
merge=$(sbatch --parsable "${wait[@]}" --dependency="afterok:$array" --chdir="$out" "$here/merge.sbatch" "$out")
echo "merge job $merge"
