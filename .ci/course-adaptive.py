#!/usr/bin/env python3
"""Summarises .ci/course-adaptive's courses: per cohort and assistance, over the patients,
the last session's unassisted error, the assistance over the course (the sum over sessions of
the assisted trials' mean force impulse), the share of sessions personalised and the gate's
refusals by reason; and, paired by patient (the same P01… in every assistance), the adaptive
course's last error and assistance against the fixed generalist's and ER's with t intervals.
Writes course-adaptive.md and course-adaptive.json into OUT."""
import json
import math
import statistics
import sys
from pathlib import Path

from tstats import mean_ci


def ci(xs):
    m, (lo, hi) = mean_ci(xs)
    return m, lo, hi


def course(path):
    p = json.loads(path.read_text())
    keys = [t["measure"]["key"] for t in p["trends"]]
    e, f = keys.index("error_cm"), keys.index("force_impulse_ns")
    s = p["sessions"]
    decisions = [x["policy"] for x in s if x.get("policy")]
    return {
        "last_error_cm": s[-1]["values"][e],
        "assistance_ns": sum(x["values"][f] or 0.0 for x in s),
        "sessions": len(s),
        "personalised": sum(d["personalised"] for d in decisions),
        # What ran, by the card's `chosen`: generalist, personalised (the fine-tune) or
        # learning-aware (the learning gate chose ar3n-teach).
        "chosen": [d.get("chosen", "personalised" if d["personalised"] else "generalist") for d in decisions],
        "refusals": [d["reason"] for d in decisions if not d["personalised"]],
        "learning_not_chosen": [d["reason"] for d in decisions if "was not chosen" in (d["reason"] or "")],
        # What the candidates refused by the safety envelope alone would have scored over
        # the generalist on the fitted patient (the envelope's cost).
        "envelope_only": [d["over_generalist"][0] for d in decisions
                          if not d["personalised"] and d.get("over_generalist")
                          and set(refusal_kind(d["reason"] or "")) <= ENVELOPE
                          and set(refusal_kind(d["reason"] or ""))],
    }


ASSISTANCES = ["personalised", "teach", "policy", "er"]

ENVELOPE = {"κ̇² envelope", "peak force envelope", "onset envelope"}


def refusal_kind(reason):
    for key, words in [
        ("first session", "first session"),
        ("no fit", "could not be fitted"),
        ("not better than the generalist", "not better than the generalist"),
        ("κ̇² envelope", "mean κ̇²"),
        ("peak force envelope", "peak force"),
        ("onset envelope", "switches on"),
        ("ER, standard population", "does not beat ER"),
        ("learning-aware: not more learned", "does not leave more learned"),
        ("learning-aware: burden", "of practice above"),
    ]:
        if words in reason:
            yield key


def main(out, cohorts):
    out = Path(out)
    rows, paired = [], []
    for cohort in cohorts or ["typical", "weak", "one-sided"]:
        by = {}
        for a in ASSISTANCES:
            runs = {p.parent.name: course(p) for p in sorted((out / f"{cohort}-{a}").glob("*/progress.json"))}
            by[a] = runs
            kinds = {}
            for c in runs.values():
                for r in c["refusals"]:
                    for k in refusal_kind(r):
                        kinds[k] = kinds.get(k, 0) + 1
            le = ci([c["last_error_cm"] for c in runs.values()])
            rows.append({
                "cohort": cohort, "assistance": a, "patients": len(runs),
                "last_error_cm": le, "assistance_ns": ci([c["assistance_ns"] for c in runs.values()]),
                "sessions_personalised": sum(c["personalised"] for c in runs.values()),
                "chosen": {k: sum(x == k for c in runs.values() for x in c["chosen"])
                           for k in ["generalist", "personalised", "learning-aware"]},
                "envelope_only": [x for c in runs.values() for x in c["envelope_only"]],
                "sessions": sum(c["sessions"] for c in runs.values()),
                "refusals": kinds,
            })
        for other in [a for a in ASSISTANCES if a != "personalised"]:
            common = sorted(set(by["personalised"]) & set(by[other]))
            d_err = [by["personalised"][k]["last_error_cm"] - by[other][k]["last_error_cm"] for k in common]
            d_ast = [by["personalised"][k]["assistance_ns"] - by[other][k]["assistance_ns"] for k in common]
            paired.append({"cohort": cohort, "against": other, "patients": len(common),
                           "last_error_cm": ci(d_err), "assistance_ns": ci(d_ast)})
    (out / "course-adaptive.json").write_text(json.dumps({"arms": rows, "paired": paired}, indent=1))
    f3 = lambda t: f"{t[0]:.3f} [{t[1]:.3f}, {t[2]:.3f}]"
    f1 = lambda t: f"{t[0]:.1f} [{t[1]:.1f}, {t[2]:.1f}]"
    md = ["| cohort | course | patients | last session's unassisted error, cm | assistance over the course, N·s "
          "| sessions not the generalist | ran: generalist / fine-tune / learning-aware "
          "| the fine-tune refused because (sessions) "
          "| refused by the envelope alone: n, their mean reward over the generalist |", "|" + " --- |" * 9]
    for r in rows:
        why = ", ".join(f"{k} {n}" for k, n in sorted(r["refusals"].items())) or "–"
        md.append(f"| {r['cohort']} | {r['assistance']} | {r['patients']} | {f3(r['last_error_cm'])} "
                  f"| {f1(r['assistance_ns'])} | {r['sessions_personalised']}/{r['sessions']} "
                  f"| {' / '.join(str(r['chosen'][k]) for k in ['generalist', 'personalised', 'learning-aware']) if r['assistance'] == 'personalised' else '–'} "
                  f"| {why} "
                  f"| {len(r['envelope_only'])}"
                  f"{', ' + format(statistics.fmean(r['envelope_only']), '+.4f') if r['envelope_only'] else ''} |")
    md += ["", "| cohort | personalised − | patients | last error, cm [95 % CI] | assistance, N·s [95 % CI] |",
           "| --- | --- | --- | --- | --- |"]
    for p in paired:
        md.append(f"| {p['cohort']} | {p['against']} | {p['patients']} | {f3(p['last_error_cm'])} | {f1(p['assistance_ns'])} |")
    (out / "course-adaptive.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
