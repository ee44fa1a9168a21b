#!/usr/bin/env python3
"""Tabulates `scripts/affordance_schedule.sh`'s validation scores per checkpoint and names the
best by the rule fixed before the run: the highest mean mask IoU over the six tasks' seen and
unseen splits (novel reported only). Writes <results>/choice.{md,json,csv}.

    scripts/affordance_schedule.py <results dir> [run's affordance.json]
"""
import glob
import json
import os
import sys

TASKS = ["lift", "kick", "pour", "stir", "sweep", "cut"]
CHOOSE_ON = ("seen", "unseen")


def main():
    out = sys.argv[1]
    record = json.load(open(sys.argv[2])) if len(sys.argv) > 2 else None
    rows = []
    for d in sorted(glob.glob(os.path.join(out, "step*"))):
        step = int(os.path.basename(d)[4:])
        cells, seeds = {}, set()
        for t in TASKS:
            files = glob.glob(os.path.join(d, f"{t}_*.json"))
            if len(files) != 1:
                sys.exit(f"{d}: expected one {t}_*.json, found {len(files)}")
            rep = json.load(open(files[0]))
            seeds.add(rep["seeds"])
            for s in rep["splits"]:
                cells[(t, s["split"])] = s["mask_iou_mean"]
        if len(seeds) != 1 or "validation" not in next(iter(seeds)):
            sys.exit(f"{d}: not one validation seed range: {sorted(seeds)}")
        score = sum(cells[(t, s)] for t in TASKS for s in CHOOSE_ON) / (len(TASKS) * len(CHOOSE_ON))
        novel = sum(cells[(t, "novel")] for t in TASKS) / len(TASKS)
        rows.append({"step": step, "score": score, "novel_mean": novel, "seeds": next(iter(seeds)), "cells": {f"{t}/{s}": v for (t, s), v in cells.items()}})
    if not rows:
        sys.exit(f"{out}: no step* folders")
    best = max(rows, key=lambda r: (r["score"], -r["step"]))  # a tie goes to the shorter schedule
    lines = [
        "# Affordance net: training length chosen on validation renders",
        "",
        f"`scripts/affordance_schedule.sh`: every checkpoint scored by `keypoints --eval --validation --perception learned-affordance --steps 0` ({rows[0]['seeds']}; learned affordance, oracle features). "
        "Rule fixed before the run: the highest mean mask IoU over the six tasks' seen and unseen splits; novel reported, not used. "
        "Step 0 is the weights the run started from.",
        "",
    ]
    if record is not None:
        c = record["train"]["config"]
        init = record["train"].get("init", {}).get("weights", "a seeded initialisation")
        lines += [f"Run: from {init}, {c['steps']} steps at lr {c['lr']} (cosine), batch {c['batch']}, crop {c['crop']}, seed {c['seed']}, {record['renders_per_task']} renders per task, commit {record['git_commit']}.", ""]
    head = "| step | " + " | ".join(TASKS) + " | seen+unseen mean | novel mean |"
    lines += ["Mask IoU seen / unseen / novel:", "", head, "|---:|" + "---|" * len(TASKS) + "---:|---:|"]
    for r in rows:
        cell = lambda t: " / ".join(f"{r['cells'][f'{t}/{s}']:.2f}" for s in ("seen", "unseen", "novel"))
        mark = "**" if r is best else ""
        lines.append(f"| {mark}{r['step']}{mark} | " + " | ".join(cell(t) for t in TASKS) + f" | {mark}{r['score']:.3f}{mark} | {r['novel_mean']:.3f} |")
    if record is None:
        lines += ["", f"Best of the checkpoints scored so far: step {best['step']} (mean {best['score']:.3f}). The run has not finished (no final record beside its weights), so nothing is chosen yet."]
    else:
        lines += ["", f"Chosen: step {best['step']} (mean {best['score']:.3f})."]
    open(os.path.join(out, "choice.md"), "w").write("\n".join(lines) + "\n")
    json.dump({"rule": "max mean mask IoU over six tasks x (seen, unseen), validation seeds; ties to fewer steps", "finished": record is not None, "best_step": best["step"], "rows": rows}, open(os.path.join(out, "choice.json"), "w"), indent=1)
    with open(os.path.join(out, "choice.csv"), "w") as f:
        f.write("step,task,split,mask_iou\n")
        for r in rows:
            for k, v in r["cells"].items():
                t, s = k.split("/")
                f.write(f"{r['step']},{t},{s},{v:.6f}\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
