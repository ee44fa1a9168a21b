#!/usr/bin/env python3
"""Ships the affordance net that `scripts/affordance_schedule.py` chose on validation renders:
copies the chosen weights (a checkpoint of the run, or its final net) to <models>/affordance.safetensors
and writes <models>/affordance.json from the run's own record, its loss curve cut at the chosen
step and the choice recorded under `train.chosen`. Refuses an unfinished choice, and does
nothing when the choice is step 0 (the weights the run started from, already shipped).
Re-export the ONNX graph afterwards: python3 scripts/export_onnx.py --perception <models>.

    scripts/ship_affordance.py <run dir> <choice.json> <models dir>
"""
import json
import os
import shutil
import sys


def main():
    run, choice_path, models = sys.argv[1:4]
    choice = json.load(open(choice_path))
    if not choice.get("finished"):
        sys.exit(f"{choice_path}: the run had not finished when it was scored; nothing to ship")
    step = choice["best_step"]
    record = json.load(open(os.path.join(run, "affordance.json")))
    steps = record["train"]["config"]["steps"]
    if step == 0:
        print(f"{choice_path}: step 0 chosen (the starting weights); nothing shipped")
        return
    if step == steps:
        weights = os.path.join(run, "affordance.safetensors")
    else:
        weights = os.path.join(run, "checkpoints", f"affordance.step{step:05d}.safetensors")
    if not os.path.exists(weights):
        sys.exit(f"{weights}: the chosen weights are missing")
    losses = record["train"]["losses"]
    # One loss every 10 steps from step 0 (`keypoints::learned::optimise`).
    every = steps // (len(losses) - 1) if len(losses) > 1 else steps
    record["train"]["losses"] = losses[: step // every + 1]
    record["train"]["chosen"] = {
        "step": step,
        "of_steps": steps,
        "rule": choice["rule"],
        "score": next(r["score"] for r in choice["rows"] if r["step"] == step),
        "choice": choice_path,
    }
    record["note"] = (
        f"weights after {step} of the run's {steps} steps (its cosine schedule), chosen on validation renders by "
        f"{choice_path}; `train.losses` is cut there, `train.seconds` is the whole run's"
    )
    os.makedirs(models, exist_ok=True)
    shutil.copyfile(weights, os.path.join(models, "affordance.safetensors"))
    with open(os.path.join(models, "affordance.json"), "w") as f:
        f.write(json.dumps(record, indent=2, ensure_ascii=False) + "\n")
    print(f"shipped {weights} (step {step} of {steps}) to {models}")


if __name__ == "__main__":
    main()
