#!/usr/bin/env python3
"""Pooled paired comparison of a sweep's arms against its control, over every task and split.

A sweep report tests each (task, arm, split) and each task pooled over its splits; this adds
the test over all tasks at once: episodes are paired by (task, split, seed), and McNemar's
exact test (two-sided) is run on the discordant pairs of each arm against the control.

    python3 scripts/pooled_pairs.py results/validation/method/episodes.jsonl [--control default]

Several files are read as one (an arm run later paired with a control stored before), and
`--margin M` adds a non-inferiority column: with w pairs won and l lost of n, d = (w - l) / n,
var = (w + l) / n^2 - d^2 / n, and the arm is non-inferior if d - 1.645 sqrt(var) > -M
(its one-sided 95 % lower bound within M of the control).

`--match ARM=CONTROL` (repeatable) pairs each named arm with its own control instead (an arm
trained from seed i against the control trained from seed i), and adds a row pooling every
matched pair.

`--against-mean ARM=A+B+C` judges ARM against the mean of several arms on each episode (an
ensemble against the single runs it averages): the sum over episodes of d = ARM's success -
the arms' mean success, with two tests, per task and pooled. The sign test over the episodes
with d != 0 (stop 53's first rule) is biased where rates exceed one half: a fourth run no
better than the others is ahead (it succeeds where one of three fails) more often than behind.
The exact permutation test is not: under the null ARM is exchangeable with the others within
each episode, so its label falls on each of the episode's policies with equal chance.
"""
import argparse
import json
import math
from collections import OrderedDict


def mcnemar_exact(wins: int, losses: int) -> float:
    n, k = wins + losses, min(wins, losses)
    if n == 0:
        return 1.0
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", nargs="+")
    ap.add_argument("--control", default=None, help="the control arm (default: the first arm read)")
    ap.add_argument("--margin", type=float, default=None, help="non-inferiority margin, a share (0.05 = 5 points)")
    ap.add_argument("--match", action="append", default=[], metavar="ARM=CONTROL", help="pair ARM with its own CONTROL (repeatable)")
    ap.add_argument("--against-mean", default=None, metavar="ARM=A+B+...", help="ARM against the per-episode mean of the named arms (sign test)")
    a = ap.parse_args()
    matched = OrderedDict()
    for m in a.match:
        arm, sep, ctl = m.partition("=")
        if not sep or not arm or not ctl:
            raise SystemExit(f"--match {m!r}: expected ARM=CONTROL")
        matched[arm] = ctl
    success, arms = {}, OrderedDict()
    for path in a.episodes:
        with open(path) as f:
            for line in f:
                r = json.loads(line)
                arms.setdefault(r["variant"], None)
                success[(r["task"], r["variant"], r["split"], r["seed"])] = bool(r["success"])
    control = a.control or next(iter(arms))
    extra = ("", "") if a.margin is None else (f" | d | lower bound | non-inferior (margin {a.margin:g}) |", "---:|---:|---|")
    print(f"| arm | successes | control | wins | losses | McNemar p{extra[0]}\n|---|---:|---:|---:|---:|---:|{extra[1]}")
    for name in arms if not matched else [m for m in matched if m in arms]:
        if name in set(matched.values()) or (not matched and name == control):
            continue
        print(row_for(a, success, [(name, matched.get(name, control))], name))
    if len(matched) > 1:
        print(row_for(a, success, list(matched.items()), "pooled over the matched pairs"))
    if a.against_mean:
        against_mean(a, success)


def against_mean(a, success) -> None:
    arm, sep, rest = a.against_mean.partition("=")
    others = [o for o in rest.split("+") if o]
    if not sep or not arm or not others:
        raise SystemExit(f"--against-mean {a.against_mean!r}: expected ARM=A+B+...")
    print(f"\n| task | {arm} | mean of {' + '.join(others)} | sum of d | episodes ahead | behind | sign test p (biased) | permutation p |\n|---|---:|---:|---:|---:|---:|---:|---:|")
    tasks = OrderedDict((k[0], None) for k in success if k[1] == arm)
    total = [0, 0.0, 0, 0, 0]
    pooled = []  # (ARM's success, successes of all k+1 policies) per episode, every task
    for task in list(tasks) + [None]:
        if task is None:
            s, m, ahead, behind, n = total
            label = "pooled"
            cells = pooled
        else:
            s = m = ahead = behind = n = 0
            cells = []
            for (t, v, split, seed), ok in success.items():
                if t != task or v != arm:
                    continue
                base = [success.get((t, o, split, seed)) for o in others]
                if any(b is None for b in base):
                    raise SystemExit(f"{', '.join(a.episodes)}: {t} {split} seed {seed} lacks an episode of {', '.join(others)}")
                mean = sum(base) / len(base)
                n += 1
                s += ok
                m += mean
                ahead += ok > mean
                behind += ok < mean
                cells.append((int(ok), int(ok) + sum(base)))
            pooled.extend(cells)
            for i, x in enumerate((s, m, ahead, behind, n)):
                total[i] += x
            label = task
        p = permutation_p(cells, len(others) + 1)
        print(f"| {label} | {s}/{n} | {m:.1f}/{n} | {s - m:+.2f} | {ahead} | {behind} | {mcnemar_exact(ahead, behind):.2g} | {p:.2g} |")


def permutation_p(cells, k) -> float:
    """Two-sided exact p of the sum of (x - mean of the others) when the arm's label falls on
    any of an episode's k policies with equal chance; cells are (x, successes of all k).
    In units of 1/(k-1): an episode with t successes adds k - t (label on a success, chance
    t/k) or -t."""
    from fractions import Fraction
    observed = sum((k - 1) * x - (t - x) for x, t in cells)
    dist = {0: Fraction(1)}
    for _, t in cells:
        if t in (0, k):
            continue
        nxt = {}
        for v, pr in dist.items():
            nxt[v + k - t] = nxt.get(v + k - t, 0) + pr * Fraction(t, k)
            nxt[v - t] = nxt.get(v - t, 0) + pr * Fraction(k - t, k)
        dist = nxt
    hi = sum(pr for v, pr in dist.items() if v >= observed)
    lo = sum(pr for v, pr in dist.items() if v <= observed)
    return float(min(Fraction(1), 2 * min(hi, lo)))


def row_for(a, success, pairs, label) -> str:
    s = c = wins = losses = n = 0
    for arm, control in pairs:
        for (task, v, split, seed), ok in success.items():
            if v != arm:
                continue
            base = success.get((task, control, split, seed))
            if base is None:
                raise SystemExit(f"{', '.join(a.episodes)}: {task} {split} seed {seed} has no '{control}' episode to pair with")
            n += 1
            s += ok
            c += base
            wins += ok and not base
            losses += base and not ok
    if n == 0:
        raise SystemExit(f"{', '.join(a.episodes)}: no episode of {', '.join(p[0] for p in pairs)}")
    row = f"| {label} | {s}/{n} | {c}/{n} | {wins} | {losses} | {mcnemar_exact(wins, losses):.2g} |"
    if a.margin is not None:
        d = (wins - losses) / n
        lower = d - 1.645 * math.sqrt(max((wins + losses) / n**2 - d * d / n, 0.0))
        row += f" {d:+.3f} | {lower:+.3f} | {'yes' if lower > -a.margin else 'no'} |"
    return row


if __name__ == "__main__":
    main()
