#!/usr/bin/env python3
"""The weak cohort with the gate's envelope as configured and opened (.ci/envelope-open): the
same patients, seeds and fine-tunes, only the decision differs. Prints how many candidates
each condition refused in the bounded run, and, paired on the patients, what the personalised
arm scored with the envelope opened against with it bounded and against ER and the generalist
(T1 -> T3 change of the unassisted error in points, T2's mean reward per decision; t-based 95 %
intervals, as docs/personal/paired.py).

    python3 .ci/envelope-open.py BOUNDED.sqlite OPEN.sqlite
"""
import os
import sqlite3
import statistics
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "docs", "personal"))
from paired import per_subject, t_quantile  # noqa: E402

CONDITIONS = [
    ("the fine-tune found nothing that validated better", "no candidate (nothing validated better than the generalist)"),
    ("not better than the generalist on the fitted patient", "not better than the generalist (fitted)"),
    ("not better than the generalist on the uncertainty draws", "not better than the generalist (draws)"),
    ("does not beat ER on the standard population", "does not beat ER (population)"),
    ("peak force", "envelope: peak force"),
    ("κ̇²", "envelope: mean κ̇²"),
    ("switches on", "envelope: assistance onset"),
]


def decisions(db):
    c = sqlite3.connect(db)
    return {code: (d, r or "") for code, d, r in c.execute(
        "SELECT s.code, p.decision, p.reason FROM personalisations p JOIN subjects s ON s.id = p.subject")}


def ci(d):
    m, n = statistics.mean(d), len(d)
    h = t_quantile(0.975, n - 1) * statistics.stdev(d) / n**0.5 if n > 1 else float("nan")
    return f"{m:+.4f} [{m - h:+.4f}, {m + h:+.4f}] (n = {n})"


def main(bounded, opened):
    db, do = decisions(bounded), decisions(opened)
    print(f"Personalised: {sum(d == 'personalised' for d, _ in db.values())} of {len(db)} bounded, "
          f"{sum(d == 'personalised' for d, _ in do.values())} of {len(do)} with the envelope opened.\n")
    print("| condition (bounded run) | candidates it refused | refused by it alone |")
    print("|---|---:|---:|")
    for words, name in CONDITIONS:
        hit = [r for d, r in db.values() if words in r]
        alone = [r for r in hit if sum(w in r for w, _ in CONDITIONS) == 1]
        print(f"| {name} | {len(hit)} | {len(alone)} |")
    sb, so = per_subject(bounded), per_subject(opened)
    changed = sorted(c for c in db if c in do and db[c][0] != do[c][0])
    if changed:
        print("\nThe subjects whose decision the envelope changed (opened − bounded, the same patient):\n")
        print("| subject | bounded | opened | T1->T3, points | T2 reward per decision |")
        print("|---|---|---|---:|---:|")
        for c in changed:
            i = int(c[1:].split("-")[0])
            d = [so[(i, "personalised")][k] - sb[(i, "personalised")][k] for k in (0, 1)]
            print(f"| {c} | {db[c][0]} | {do[c][0]} | {d[0]:+.3f} | {d[1]:+.5f} |")
    print("\nPaired on the patients (personalised arm):\n")
    for k, what in [(0, "T1->T3 change, points"), (1, "T2 reward per decision")]:
        print(f"- {what}:")
        for label, a, b in [("opened − bounded", so, sb), ("opened − ER", so, so), ("opened − generalist", so, so),
                            ("bounded − ER", sb, sb)]:
            other = {"opened − bounded": "personalised", "opened − ER": "er", "opened − generalist": "policy",
                     "bounded − ER": "er"}[label]
            d = [a[(i, "personalised")][k] - b[(i, other)][k] for (i, arm) in a
                 if arm == "personalised" and (i, other) in b]
            print(f"  - {label}: {ci(d)}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(*sys.argv[1:])
