#!/usr/bin/env bash
# Chooses the policy's default training length on VALIDATION seeds (issue 17): per task, 40
# demonstrations, epochs ∈ {16 (the old 600-step default on 40 demos), 50, 100}, the best
# validation-loss check kept (--keep-best; the default was then to keep it), 10 closed-loop
# episodes per split on the validation range.
# Writes results/validation/epochs/<task>_<epochs>/ (table.md, table.json, episodes.jsonl).
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/afford2act}
out=results/validation/epochs
mkdir -p "$out"
for task in ${TASKS:-stir lift}; do
  for epochs in ${EPOCHS:-16 50 100}; do
    dir="$out/${task}_${epochs}"
    "$bin" train --task "tasks/$task.toml" --demos 40 --epochs "$epochs" --keep-best --out "$dir/model" 2>&1 | grep -v "^render:" | tee "$dir.train.log"
    "$bin" eval --checkpoint "$dir/model" --task "tasks/$task.toml" --episodes 10 --validation --out "$dir" 2>&1 | grep -v "^render:" | tail -12
  done
done
