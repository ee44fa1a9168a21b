#!/usr/bin/env bash
# The same runs as choose_epochs.sh with the last step's weights kept (the default now), to separate
# the training length from the checkpoint selection. Writes results/validation/epochs/<task>_<epochs>_last/.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/afford2act}
out=results/validation/epochs
for run in ${RUNS:-lift:50 stir:100 lift:100}; do
  task=${run%%:*}; epochs=${run##*:}
  dir="$out/${task}_${epochs}_last"
  "$bin" train --task "tasks/$task.toml" --demos 40 --epochs "$epochs" --out "$dir/model" 2>&1 | grep -v "^render:" | tee "$dir.train.log"
  "$bin" eval --checkpoint "$dir/model" --task "tasks/$task.toml" --episodes 10 --validation --out "$dir" 2>&1 | grep -v "^render:" | tail -12
done
