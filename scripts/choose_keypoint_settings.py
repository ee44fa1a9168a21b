#!/usr/bin/env python3
"""Chooses the keypoint pipeline's mask smoothing and tracker variant on the validation seeds
(issue 16: no setting may be chosen on the seeds a table reports), then re-measures the chosen
settings' tables on the keypoint test seeds.

  scripts/choose_keypoint_settings.py [--bin target/release/afford2act] [--test]

Rules, fixed before any run (the numbers they read are the validation tables):
  smoothing: radius 0 or 1 for the affordance mask, per perception (oracle, learned); the one
    with the higher mean "same part" rate over the six tasks x three splits, ties to 0.
  tracker: `lk` (with the in-hand prior) or `lk-nohand`, oracle perception at the chosen
    smoothing; the lower mean of the per-cell median track errors (18 cells).
Validation tables: results/validation/keypoints/<setting>/; the choice:
results/validation/keypoints/choice.md. With --test, the chosen settings (plus the other
tracker, as the ablation) are measured on the test seeds into results/keypoints/.
"""
import argparse, json, pathlib, subprocess, sys

TASKS = ["lift", "kick", "pour", "stir", "sweep", "cut"]
VAL = pathlib.Path("results/validation/keypoints")


def run(b, task, perception, tracker, smooth, out, validation):
    cmd = [b, "keypoints", "--eval", "--task", f"tasks/{task}.toml", "--perception", perception,
           "--tracker", tracker, "--smooth", str(smooth), "--results", str(out)]
    if validation:
        cmd.append("--validation")
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def table(out, task, perception):
    # <task>_afford2act_<aff>_<feat>_<tracker label>.json; one per folder and backend pair.
    hits = sorted(pathlib.Path(out).glob(f"{task}_afford2act_{perception}_{perception}_*.json"))
    if len(hits) != 1:
        sys.exit(f"{out}: expected one {task}/{perception} table, found {len(hits)}")
    return json.loads(hits[0].read_text())["splits"]


def mean(xs):
    return sum(xs) / len(xs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/release/afford2act")
    ap.add_argument("--test", action="store_true")
    a = ap.parse_args()
    lines = ["# Keypoint settings chosen on the validation seeds", "",
             "`scripts/choose_keypoint_settings.py`; `keypoints --eval --validation`, 5 expert episodes"
             " per split, 150 steps. Rules (fixed before the runs): smoothing radius 0 or 1 by the"
             " higher mean same-part rate over 6 tasks x 3 splits (ties to 0), per perception; then"
             " the tracker, `lk` or `lk-nohand`, by the lower mean median track error (oracle"
             " perception).", ""]
    chosen = {}
    for perception in ["oracle", "learned"]:
        score = {}
        for smooth in [0, 1]:
            out = VAL / f"{perception}-smooth{smooth}"
            for t in TASKS:
                run(a.bin, t, perception, "lk", smooth, out, True)
            score[smooth] = mean([s["same_part"] for t in TASKS for s in table(out, t, perception)])
            iou = mean([s["mask_iou_mean"] for t in TASKS for s in table(out, t, perception)])
            lines.append(f"- {perception}, smoothing {smooth}: mean same part {score[smooth]:.4f}, mean mask IoU {iou:.4f}")
        chosen[perception] = 1 if score[1] > score[0] else 0
        lines.append(f"- **{perception}: smoothing {chosen[perception]}**")
    s0 = chosen["oracle"]
    err = {"lk": mean([s["track_error_median_px"] for t in TASKS for s in table(VAL / f"oracle-smooth{s0}", t, "oracle")])}
    out = VAL / f"oracle-smooth{s0}-nohand"
    for t in TASKS:
        run(a.bin, t, "oracle", "lk-nohand", s0, out, True)
    err["lk-nohand"] = mean([s["track_error_median_px"] for t in TASKS for s in table(out, t, "oracle")])
    tracker = min(err, key=lambda k: (err[k], k != "lk"))
    lines += [f"- tracker `lk`: mean median track error {err['lk']:.3f} px; `lk-nohand`: {err['lk-nohand']:.3f} px",
              f"- **tracker: `{tracker}`**", ""]
    VAL.mkdir(parents=True, exist_ok=True)
    (VAL / "choice.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    json.dump({"smooth": chosen, "tracker": tracker}, open(VAL / "choice.json", "w"), indent=2)
    if a.test:
        for t in TASKS:
            for tr in ["lk", "lk-nohand"]:
                run(a.bin, t, "oracle", tr, chosen["oracle"], "results/keypoints", False)
            run(a.bin, t, "learned", tracker, chosen["learned"], "results/keypoints", False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
