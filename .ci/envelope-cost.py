#!/usr/bin/env python3
"""What the gate's safety envelope cost in the adaptive-course runs (issue 36, docs/courses.md):
for every refit decision in the patients' reports (`progress.json` under OUT/*-personalised/P*),
which conditions refused the candidate, how many candidates each envelope bound refused, and
what the candidates a bound refused scored on the gate's other questions (reward per decision
over the generalist and over ER on the fitted patient, paired, 95 % intervals).

    python3 .ci/envelope-cost.py OUT [OUT…]     (the directories .ci/course-adaptive wrote)
"""
import glob
import json
import os
import sys

BOUNDS = {
    "peak force": "peak force",
    "κ̇²": "mean κ̇²",
    "switches on": "assistance onset",
}
OTHERS = {
    "not better than the generalist on the fitted patient": "not better than the generalist (fitted)",
    "not better than the generalist on the uncertainty draws": "not better than the generalist (draws)",
    "does not beat ER on the standard population": "does not beat ER (population)",
}


def main(outs):
    rows = []
    for out in outs:
        for f in sorted(glob.glob(os.path.join(out, "*-personalised", "P*", "progress.json"))):
            cohort = f.split(os.sep)[-3].removesuffix("-personalised")
            for s in json.load(open(f))["sessions"]:
                p = s.get("policy")
                if not p or p.get("over_generalist") is None:
                    continue  # the first session: nothing fitted, no candidate
                reason = p.get("reason") or ""
                rows.append((os.path.basename(out.rstrip("/")), cohort, p, reason))
    if not rows:
        sys.exit("no refit decisions with a candidate under " + ", ".join(outs))
    print(f"{len(rows)} candidates gated ({sum(r[2]['personalised'] for r in rows)} personalised)\n")
    print("| condition | candidates it refused | of them refused by it alone |")
    print("|---|---:|---:|")
    for words, name in list(OTHERS.items()) + list(BOUNDS.items()):
        hit = [r for r in rows if words in r[3]]
        alone = [r for r in hit if sum(w in r[3] for w in list(OTHERS) + list(BOUNDS)) == 1]
        print(f"| {name} | {len(hit)} | {len(alone)} |")
    bound_hit = [r for r in rows if any(w in r[3] for w in BOUNDS)]
    print(f"\nRefused by an envelope bound: {len(bound_hit)} of {len(rows)}.")
    fmt = lambda c: "–" if c is None else f"{c[0]:+.4f} [{c[1]:+.4f}, {c[2]:+.4f}]"
    if bound_hit:
        print("\n| run | cohort | bound | over the generalist (fitted) | over ER (fitted) |")
        print("|---|---|---|---|---|")
        for run, cohort, p, reason in bound_hit:
            b = ", ".join(n for w, n in BOUNDS.items() if w in reason)
            print(f"| {run} | {cohort} | {b} | {fmt(p['over_generalist'])} | {fmt(p['over_er_fitted'])} |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
