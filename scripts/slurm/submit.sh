#!/bin/bash
# Runs a sweep on a Slurm cluster: one job trains (or finds in the cache) every policy the
# sweep needs, a job array of SHARDS runs the episodes once it succeeded, and a last job
# merges the shards into the report once every array task did.
#   scripts/slurm/submit.sh sweeps/generalization.toml 8 [sweep args, e.g. --out DIR]
# Prints the three job ids; `squeue` shows them; logs go to $A2A_SLURM_LOGS (default .).
set -euo pipefail
spec=${1:?usage: submit.sh SPEC SHARDS [sweep args]}
shards=${2:?usage: submit.sh SPEC SHARDS [sweep args]}
shift 2
bin=${AFFORD2ACT:-./target/release/afford2act}
logs=${A2A_SLURM_LOGS:-.}
here=$(dirname "$0")
train=$(sbatch --parsable --job-name=a2a-train --output="$logs/slurm-train-%j.out" --wrap "$bin sweep --spec $spec --train-only $*")
array=$(sbatch --parsable --dependency=afterok:$train --array=0-$((shards - 1)) --output="$logs/slurm-%A_%a.out" "$here/sweep.sbatch" "$spec" "$@")
merge=$(sbatch --parsable --dependency=afterok:$array --job-name=a2a-merge --output="$logs/slurm-merge-%j.out" --wrap "$bin sweep merge --spec $spec $*")
echo "train $train array $array merge $merge"
