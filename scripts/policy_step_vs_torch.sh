#!/usr/bin/env bash
# Issue 17's speed target, measured in one run on this machine: one AdamW step of the policy at
# batch 128 in PyTorch (scripts/torch_policy_step.py, same architecture) and on the project's
# native engine (`bench --suite train-step`), at 1 and 2 threads; writes
# results/bench/train_step_vs_torch.{md,json}. Optional, never in CI: PyTorch is installed into
# its own virtual environment (.venv-torch, or TORCH_PYTHON=/path/to/python of one you have).
set -euo pipefail
cd "$(dirname "$0")/.."
py=${TORCH_PYTHON:-}
if [ -z "$py" ]; then
  [ -x .venv-torch/bin/python ] || { python3 -m venv .venv-torch && .venv-torch/bin/pip install --quiet torch; }
  py=.venv-torch/bin/python
fi
bin=${BIN:-target/release/afford2act}
[ -x "$bin" ] || cargo build --release
t1=$("$py" scripts/torch_policy_step.py --threads 1)
t2=$("$py" scripts/torch_policy_step.py --threads 2)
"$bin" bench --suite train-step --out out/train-step > /dev/null
python3 - "$t1" "$t2" out/train-step/train-step.json <<'PY'
import json, sys, platform, subprocess
t1, t2 = json.loads(sys.argv[1]), json.loads(sys.argv[2])
native = {f["name"]: f["value"] for f in json.load(open(sys.argv[3]))["figures"]}
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
rows = [(1, t1["ms_per_step"], native["native_train_step_1t_ms"]), (2, t2["ms_per_step"], native["native_train_step_2t_ms"])]
commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True).stdout.strip()
md = [
    "# One policy training step: native engine vs PyTorch (issue 17)", "",
    f"Machine: {cpu}, {subprocess.run(['nproc'], capture_output=True, text=True).stdout.strip()} cores; commit {commit}; torch {t1['torch']};",
    f"batch {t1['batch']}, {t1['parameters']} parameters (the default PolicyConfig), AdamW, MSE + 0.5 BCE.",
    f"Candle's autograd on the same step: {native['candle_train_step_ms']:.1f} ms.", "",
    "| threads | PyTorch ms/step | native ms/step | native / PyTorch |", "|---:|---:|---:|---:|",
] + [f"| {t} | {p:.1f} | {n:.1f} | {n / p:.2f} |" for t, p, n in rows]
open("results/bench/train_step_vs_torch.md", "w").write("\n".join(md) + "\n")
json.dump({"cpu": cpu, "commit": commit, "torch": t1, "torch_2t": t2, "native": native}, open("results/bench/train_step_vs_torch.json", "w"), indent=1)
print("\n".join(md))
PY
