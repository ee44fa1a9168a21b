#!/usr/bin/env python3
"""Compares two backends' `keypoints --eval` tables task by task (every quality column; the
timing columns are reported side by side, not compared) and writes a Markdown summary.

  scripts/compare_keypoint_tables.py DIR A B [--out FILE]
e.g. DIR=results/onnx/keypoints A=learned B=onnx compares
<task>_afford2act_learned_learned_lucas-kanade_redetect.json with the onnx one.
"""
import argparse, json, pathlib, sys

QUALITY = ["mask_iou_mean", "same_part", "on_affordance", "canonical_error_median",
           "track_error_median_px", "track_error_p90_px", "track_kept", "steps"]
TIMING = ["first_frame_ms_median", "tracking_ms_per_step_median"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--out")
    args = ap.parse_args()
    d = pathlib.Path(args.dir)
    lines = [f"# Keypoint tables: `{args.a}` against `{args.b}`", "",
             "Every quality column of `keypoints --eval` compared split by split (max |difference|"
             " over the splits); first-frame medians side by side.", "",
             "| task | splits | max diff (quality columns) | columns that differ | first frame ms " + args.a + " | " + args.b + " |",
             "|---|---:|---:|---|---|---|"]
    worst = 0.0
    for fa in sorted(d.glob(f"*_afford2act_{args.a}_{args.a}_*.json")):
        fb = pathlib.Path(str(fa).replace(f"_{args.a}_{args.a}_", f"_{args.b}_{args.b}_"))
        if not fb.exists():
            print(f"{fb}: missing", file=sys.stderr)
            return 1
        ta, tb = json.loads(fa.read_text()), json.loads(fb.read_text())
        if ta["seeds"] != tb["seeds"]:
            print(f"{fa.name} and {fb.name}: different seeds", file=sys.stderr)
            return 1
        diff, differ = 0.0, []
        for sa, sb in zip(ta["splits"], tb["splits"], strict=True):
            assert sa["split"] == sb["split"]
            for k in QUALITY:
                dk = abs(sa[k] - sb[k])
                diff = max(diff, dk)
                if dk > 0 and k not in differ:
                    differ.append(k)
        worst = max(worst, diff)
        ff = lambda t: " / ".join(f"{s['first_frame_ms_median']:.1f}" for s in t["splits"])
        lines.append(f"| {ta['task']} | {len(ta['splits'])} | {diff:.2e} | {', '.join(differ) or 'none'} | {ff(ta)} | {ff(tb)} |")
    lines += ["", f"Largest difference: {worst:.2e}."]
    text = "\n".join(lines) + "\n"
    if args.out:
        pathlib.Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
