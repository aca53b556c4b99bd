#!/usr/bin/env python3
"""The online gain-scale layer against the same cohort without it (docs/personalisation.md).

Two study databases of the same cohort (the same study seed, so subject i of an arm is the
same patient in both), one run with `ar3n study run --offline --cohort N --online-scale` and
one without. For each arm that runs the policy: the paired difference, with the layer minus
without, of the T1 -> T3 change (points) and of T2's mean reward per decision, with t-based 95 %
intervals; and the mean gain in T2 (kept samples), to show what the layer did.

    python3 docs/personal/online.py WITH.sqlite WITHOUT.sqlite
"""
import sqlite3
import statistics
import sys

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from paired import arm_labels, per_subject, t_quantile  # noqa: E402


def kappa_t2(db):
    c = sqlite3.connect(db)
    arms = arm_labels(c)
    out = {}
    for code, k in c.execute(
        """SELECT sub.code, AVG(x.kappa) FROM trials t JOIN runs r ON t.run = r.id
           JOIN subjects sub ON r.subject = sub.id JOIN samples x ON x.trial = t.id
           WHERE t.name = 'T2' GROUP BY sub.code"""
    ):
        idx, label = code[1:].split("-")
        out[(int(idx), arms[label])] = k
    return out


def main(with_db, without_db):
    a, b = per_subject(with_db), per_subject(without_db)
    ka, kb = kappa_t2(with_db), kappa_t2(without_db)
    for arm in sorted({arm for _, arm in a if arm in ("policy", "personalised")}):
        pairs = [i for (i, x) in a if x == arm and (i, arm) in b]
        print(f"{arm}: {len(pairs)} patients; T2 mean kappa {statistics.mean(ka[(i, arm)] for i in pairs):.3f} "
              f"with the layer, {statistics.mean(kb[(i, arm)] for i in pairs):.3f} without")
        for k, what, unit in [(0, "T1->T3 change", "points"), (1, "T2 reward per decision", "")]:
            d = [a[(i, arm)][k] - b[(i, arm)][k] for i in pairs]
            m, n = statistics.mean(d), len(d)
            h = t_quantile(0.975, n - 1) * statistics.stdev(d) / n**0.5
            print(f"  with - without  {what:<23} {m:+.4f} [{m - h:+.4f}, {m + h:+.4f}] {unit} (n = {n})")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
