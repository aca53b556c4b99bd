#!/usr/bin/env python3
"""Paired arms of a virtual cohort with a personalised arm (docs/personalisation.md).

Reads a study database written by `ar3n study run --offline --cohort N`: subject i has the same
patient in every arm (codes V00i-A, V00i-B, ...). Per subject: the T1 -> T3 change of the mean
tracking error over the kept samples of each phase (as the offline cohort's own summary), and
the mean reward per decision over its T2 trials. Per pair of arms: the mean paired difference
with its t-based 95 % interval (the t quantile from the standard library's statistics module:
no scipy on a fresh machine).

    python3 docs/personal/paired.py STUDY.sqlite [BASE_ARM]   (default: personalised)
"""
import json
import sqlite3
import statistics
import sys
from statistics import NormalDist


def t_quantile(q, df):
    """The t distribution's quantile by Cornish-Fisher expansion (good to 1e-4 for df >= 5)."""
    z = NormalDist().inv_cdf(q)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    return z + g1 / df + g2 / df**2 + g3 / df**3


def arm_labels(c):
    """Label -> the arm as `--arms` spells it, from its kind and parameters (schema 8)."""

    def num(x):
        t = repr(float(x))
        return t[:-2] if t.endswith(".0") else t

    out = {}
    for label, kind, p1, p2 in c.execute("SELECT label, kind, param_1, param_2 FROM arms"):
        out[label] = ":".join([kind] + [num(p) for p in (p1, p2) if p is not None])
    return out


def per_subject(db):
    """(patient index, arm) -> (T1 -> T3 change in percent, T2's mean reward per decision)."""
    c = sqlite3.connect(db)
    arms = arm_labels(c)
    rows = c.execute(
        """SELECT sub.code, t.name, AVG(x.error_cm), s.summary_json
           FROM trials t JOIN runs r ON t.run = r.id JOIN subjects sub ON r.subject = sub.id
           JOIN summaries s ON s.trial = t.id JOIN samples x ON x.trial = t.id
           GROUP BY t.id"""
    ).fetchall()
    per = {}
    for code, phase, err, js in rows:
        idx, label = code[1:].split("-")
        d = per.setdefault((int(idx), arms[label]), {"e": {}, "r": []})
        d["e"].setdefault(phase, []).append(err)
        if phase == "T2":
            d["r"].append(json.loads(js)["metrics"]["mean_reward"])
    subj = {}
    for (i, arm), d in per.items():
        t1, t3 = statistics.mean(d["e"]["T1"]), statistics.mean(d["e"]["T3"])
        subj[(i, arm)] = (100 * (t3 - t1) / t1, statistics.mean(d["r"]))
    return subj


def main(db, base="personalised"):
    subj = per_subject(db)
    names = sorted({a for _, a in subj})
    print(f"{db}: {len({i for i, _ in subj})} patients, arms {', '.join(names)}")
    for a in names:
        ch = [v[0] for (i, arm), v in subj.items() if arm == a]
        rw = [v[1] for (i, arm), v in subj.items() if arm == a]
        print(f"  {a:<13} T1->T3 {statistics.mean(ch):+6.2f} %   T2 reward {statistics.mean(rw):+.4f}")
    for other in [n for n in names if n != base]:
        for k, what, unit in [(0, "T1->T3 change", "points"), (1, "T2 reward per decision", "")]:
            d = [subj[(i, base)][k] - subj[(i, other)][k] for (i, arm) in subj if arm == base and (i, other) in subj]
            m, n = statistics.mean(d), len(d)
            h = t_quantile(0.975, n - 1) * statistics.stdev(d) / n**0.5
            print(f"  {base} - {other:<6} {what:<23} {m:+.4f} [{m - h:+.4f}, {m + h:+.4f}] {unit} (n = {n})")


if __name__ == "__main__":
    main(*sys.argv[1:3])
