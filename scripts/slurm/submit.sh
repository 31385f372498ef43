#!/usr/bin/env bash
# Submit a sweep to Slurm as an N-task job array and a merge job that runs after it, whatever
# the tasks' outcome (afterany: a failed task makes the merge report the missing runs, never
# leaves it pending):
#
#   scripts/slurm/submit.sh [options] PLAN.toml OUT N
#
#   --bin PATH         the smc-servo binary (default: $SMC_SERVO, else smc-servo on the PATH),
#                      checked before anything is submitted
#   --partition P, --account A, --time T   passed to sbatch for every job
#   --batch B, --backend X                 passed to each task's `smc-servo sweep`
#   --sbatch "OPTS"    further sbatch options for every job (word-split)
#   --wait             return when the merge has finished, with its exit status
#
# PLAN and OUT may be relative: they are made absolute here (the jobs run in OUT). Task I runs
# shard I/N into OUT/shard-I and logs to OUT/logs/; the merge writes OUT/merged. Re-run a failed
# task alone with the command this prints (`sbatch --array=I ...`), then the merge.
# The same pattern on Kubernetes: an indexed Job of N completions running
# `smc-servo sweep PLAN --shard $((JOB_COMPLETION_INDEX + 1))/N --out OUT/shard-...` on a shared
# volume, then a Job running `smc-servo sweep merge OUT/shard-* --out OUT/merged`.
set -euo pipefail
usage="usage: submit.sh [--bin PATH] [--partition P] [--account A] [--time T] [--batch B] [--backend X] [--sbatch OPTS] [--wait] PLAN.toml OUT N"
bin=${SMC_SERVO:-}
sb=()
task=()
wait=()
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) bin=${2:?$usage}; shift 2 ;;
    --partition|--account|--time) sb+=("$1=${2:?$usage}"); shift 2 ;;
    --batch|--backend) task+=("$1" "${2:?$usage}"); shift 2 ;;
    --sbatch) read -r -a extra <<< "${2:?$usage}"; sb+=("${extra[@]}"); shift 2 ;;
    --wait) wait=(--wait); shift ;;
    -h|--help) echo "$usage"; exit 0 ;;
    -*) echo "submit.sh: unknown option $1 ($usage)" >&2; exit 2 ;;
    *) args+=("$1"); shift ;;
  esac
done
[ ${#args[@]} -eq 3 ] || { echo "$usage" >&2; exit 2; }
plan=$(realpath -m -- "${args[0]}")
out=$(realpath -m -- "${args[1]}")
n=${args[2]}
[[ "$n" =~ ^[1-9][0-9]*$ ]] || { echo "submit.sh: N must be a positive integer (got $n)" >&2; exit 2; }
[ -f "$plan" ] || { echo "submit.sh: $plan: no such plan file" >&2; exit 2; }
if [ -z "$bin" ]; then bin=$(command -v smc-servo || true); fi
[ -n "$bin" ] || { echo "submit.sh: no smc-servo binary: pass --bin PATH or set SMC_SERVO" >&2; exit 2; }
bin=$(realpath -m -- "$bin")
[ -x "$bin" ] || { echo "submit.sh: $bin is not an executable file" >&2; exit 2; }
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out/logs"
common=("${sb[@]}" --chdir="$out" --export="ALL,SMC_SERVO=$bin")
array=$(sbatch --parsable "${common[@]}" --array="1-$n" --output="$out/logs/sweep-%A_%a.out" \
  "$here/sweep.sbatch" "$plan" "$out" "$n" "${task[@]}")
echo "array job $array (logs in $out/logs); re-run task I alone with:"
echo "  sbatch ${common[*]} --array=I --output=$out/logs/sweep-%A_%a.out $here/sweep.sbatch $plan $out $n ${task[*]}"
merge=$(sbatch --parsable "${common[@]}" "${wait[@]}" --dependency="afterany:$array" \
  --output="$out/logs/merge-%j.out" "$here/merge.sbatch" "$out")
echo "merge job $merge"
