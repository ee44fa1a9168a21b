#!/usr/bin/env bash
# Re-measures every table that reads the shipped learned perception nets (models/), in the
# order the README's tables quote them: the learned keypoint tables and E1's learned column
# (keypoint test seeds), the ONNX backend's tables and their agreement with candle's, then the
# quick and paper suites. Run it after shipping a new net (scripts/ship_affordance.py) and
# re-exporting it (scripts/export_onnx.py --perception models).
#   AFFORD2ACT_BIN=target/release/afford2act scripts/remeasure_learned.sh [--no-suites]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${AFFORD2ACT_BIN:-target/release/afford2act}
TASKS="lift kick pour stir sweep cut"
for t in $TASKS; do
  "$BIN" keypoints --task "tasks/$t.toml" --eval --perception learned
  "$BIN" keypoints --task "tasks/$t.toml" --eval --strategy afford2act \
    --perception learned-affordance --steps 0 --results results/keypoints/e1
done
mkdir -p results/onnx/keypoints
for t in $TASKS; do
  cp "results/keypoints/${t}_afford2act_learned_learned_lucas-kanade_redetect".{json,md} results/onnx/keypoints/
  "$BIN" keypoints --task "tasks/$t.toml" --eval --perception onnx --results results/onnx/keypoints
done
python3 scripts/compare_keypoint_tables.py results/onnx/keypoints learned onnx \
  --out results/onnx/keypoints/agreement.md
[ "${1:-}" = "--no-suites" ] && exit 0
"$BIN" bench --suite quick
"$BIN" bench --suite paper
