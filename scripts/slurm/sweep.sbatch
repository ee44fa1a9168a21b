#!/bin/bash
# One shard of a sweep per array task: `sbatch --array=0-$((N-1)) sweep.sbatch SPEC [sweep args]`.
# The array's size is the shard count, its index the shard; every shard appends to its own
# records file under the sweep's --out, so a requeued task resumes where it was killed.
# Run from the repository root (a shared filesystem: the policy cache and --out are shared).
#SBATCH --job-name=a2a-sweep
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
spec=${1:?usage: sbatch --array=0-N sweep.sbatch SPEC [sweep args]}
shift
: "${SLURM_ARRAY_TASK_ID:?submit as a job array (sbatch --array=...)}"
count=${SLURM_ARRAY_TASK_COUNT:-$((SLURM_ARRAY_TASK_MAX + 1))}
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-2}
exec "${AFFORD2ACT:-./target/release/afford2act}" sweep --spec "$spec" --shard "$SLURM_ARRAY_TASK_ID/$count" "$@"
