#!/usr/bin/env bash
# Chooses the affordance net's training length on validation renders: scores every checkpoint
# a `train-perception --save-every N` run wrote (and the weights it started from, as step 0)
# with `keypoints --eval --validation --perception learned-affordance --steps 0` (the first
# frame's mask against the ground-truth part, the pipeline's quantile inside the task's
# workspace, on the validation seeds), then `scripts/affordance_schedule.py` tabulates them and
# names the best by the rule fixed before the run: the highest mean mask IoU over the six tasks'
# seen and unseen splits (novel reported, never used to choose).
#
#   scripts/affordance_schedule.sh <run dir> <results dir> [start weights] [episodes]
#
# <run dir> holds checkpoints/affordance.step*.safetensors and the final affordance.safetensors
# (named by its step count from affordance.json; scored once it exists). Each candidate is scored in a scratch folder
# whose models/affordance.safetensors is that candidate (the backends read models/ from the
# working directory); the descriptor net is not used (oracle features).
set -euo pipefail
run=$(realpath "$1"); out=$(realpath -m "$2"); start=${3:-}; episodes=${4:-10}
root=$(cd "$(dirname "$0")/.." && pwd)
bin=${AFFORD2ACT_BIN:-$root/target/release/afford2act}
[ -x "$bin" ] || { echo "no binary at $bin (cargo build --release, or set AFFORD2ACT_BIN)" >&2; exit 1; }
mkdir -p "$out"
declare -a cands=()
[ -n "$start" ] && cands+=("0:$(realpath "$start")")
for f in "$run"/checkpoints/affordance.step*.safetensors; do
  n=$(basename "$f" .safetensors); n=${n#affordance.step}; cands+=("$((10#$n)):$f")
done
# The final net once the run has finished (its record names its length); scoring can start on
# the checkpoints while it trains.
if [ -f "$run/affordance.json" ]; then
  final_steps=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['train']['config']['steps'])" "$run/affordance.json")
  cands+=("$final_steps:$run/affordance.safetensors")
fi
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
for d in tasks scenes robots prompts; do ln -s "$root/$d" "$scratch/$d"; done
mkdir -p "$scratch/models"
for c in "${cands[@]}"; do
  step=${c%%:*}; weights=${c#*:}
  dest="$out/step$(printf %05d "$step")"
  ln -sf "$weights" "$scratch/models/affordance.safetensors"
  for t in lift kick pour stir sweep cut; do
    if ls "$dest"/${t}_*.json >/dev/null 2>&1; then continue; fi  # resumable
    echo "step $step: $t"
    (cd "$scratch" && "$bin" keypoints --task "tasks/$t.toml" --eval --validation --perception learned-affordance \
      --steps 0 --episodes "$episodes" --results "$dest" > /dev/null)
  done
done
if [ -f "$run/affordance.json" ]; then
  python3 "$root/scripts/affordance_schedule.py" "$out" "$run/affordance.json"
else
  python3 "$root/scripts/affordance_schedule.py" "$out"
fi
