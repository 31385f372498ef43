#!/usr/bin/env bash
# One shard of a sweep per array task:
#
#   sbatch --array=1-N scripts/slurm/sweep.sbatch PLAN.toml OUT N [sweep options]
#
# Task I runs `smc-servo sweep PLAN.toml --shard I/N` into OUT/shard-I on the CPUs Slurm gave
# it. N is an argument (not the array's size), so a failed task is re-run alone with
# `sbatch --array=I ... sweep.sbatch PLAN OUT N`. A shard stopped midway (scancel, the time
# limit: SIGTERM, exit 143, the folder marked interrupted) is resumed by its next run; any
# other earlier folder is started over. The binary is $SMC_SERVO, else `smc-servo` on the PATH,
# checked first. scripts/slurm/submit.sh submits the array and its merge.
#SBATCH --job-name=smc-sweep
#SBATCH --cpus-per-task=1
#SBATCH --output=smc-sweep-%A_%a.out
set -euo pipefail
usage="usage: sbatch --array=1-N sweep.sbatch PLAN.toml OUT N [sweep options]"
plan=${1:?$usage}
out=${2:?$usage}
n=${3:?$usage}
shift 3
: "${SLURM_ARRAY_TASK_ID:?run this as an array job: sbatch --array=1-N ...}"
bin=${SMC_SERVO:-$(command -v smc-servo || true)}
if [ -z "$bin" ] || [ ! -x "$bin" ]; then
  echo "sweep.sbatch: no smc-servo binary (${bin:-not on the PATH}): set SMC_SERVO or pass submit.sh --bin" >&2
  exit 2
fi
i=$SLURM_ARRAY_TASK_ID
dir="$out/shard-$i"
mode=(--force)
if grep -qs '"interrupted": true' "$dir/sweep.json"; then mode=(--resume); fi
mkdir -p "$out"
exec "$bin" sweep "$plan" --shard "$i/$n" --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$dir" "${mode[@]}" "$@"
