#!/usr/bin/env bash
# Slurm job array: one task per shard of a disperse sweep, all writing into one results
# directory on shared storage. Submit with, e.g.
#
#   sbatch --array=0-31 deploy/slurm-sweep.sh examples/sweeps/entry-lhs.toml /shared/results/entry
#
# The array size is the shard count (0-based task ids 0..N-1). A task that is pre-empted or
# killed is simply resubmitted: `--resume` continues its shard from the last complete batch,
# without losing or duplicating a case. The directory is the dataset; there is nothing to merge.
#SBATCH --job-name=disperse-sweep
#SBATCH --cpus-per-task=8
#SBATCH --mem=4G
#SBATCH --time=12:00:00
#SBATCH --requeue
#SBATCH --output=disperse-%A_%a.log
set -euo pipefail
spec="${1:?usage: sbatch --array=0-(N-1) slurm-sweep.sh SPEC OUT_DIR}"
out="${2:?usage: sbatch --array=0-(N-1) slurm-sweep.sh SPEC OUT_DIR}"
count="${SLURM_ARRAY_TASK_COUNT:?run as a job array (sbatch --array=0-N)}"
index="${SLURM_ARRAY_TASK_ID:?run as a job array}"
exec "${DISPERSE:-disperse}" sweep "$spec" --out "$out" \
  --shard "${index}/${count}" --threads "${SLURM_CPUS_PER_TASK:-1}" --resume
