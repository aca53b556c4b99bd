#!/usr/bin/env python3
"""The frontier's tables and goals from the analyses `.ci/frontier` wrote (docs/teaching.md).

Learning is −(T1→T3 change) in points (more is better); the burden is the share of T2 above the
1 cm ceiling; smoothness the force's rate of change (rms, N/s, 50 Hz samples) and Σ Δκ² per s.
Paired by patient (V001-A and V001-F are one patient): d = teach − arm, its 95 % t interval.
The goals and their margins were written before the first run (docs/teaching.md).
"""
import json
import math
import statistics
import sys
from pathlib import Path

COHORTS = ["typical", "weak", "skilled"]
RESPONSES = ["saturating", "linear", "challenge-point"]
BANDS_AND_CONSTANTS = ["er", "er:0.5", "er:0.7", "er:0.9", "const:0.25", "const:0.5"]
MARGIN_PT = 1.0  # non-inferiority margin on learning, points
BURDEN_SLACK_PT = 0.5  # "no more time above the ceiling", points of time


def t975(df):
    """The 97.5 % quantile of Student's t (Cornish–Fisher from the normal's, |error| < 1e-3 for df ≥ 10)."""
    z = 1.959964
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    return z + g1 / df + g2 / df**2


def paired(a, b):
    d = [x - y for x, y in zip(a, b)]
    if len(d) < 2:
        raise SystemExit(f"a paired interval needs 2 patients or more, got {len(d)}")
    m = statistics.fmean(d)
    h = t975(len(d) - 1) * statistics.stdev(d) / math.sqrt(len(d))
    return m, m - h, m + h


def load(path):
    a = json.loads(Path(path).read_text())
    label = lambda shown: shown[shown.index("(") + 1 : -1]
    learning, practice = {}, {}
    for s in a["subjects"]:
        index = int(s["code"][1:].split("-")[0])
        learning.setdefault(label(s["arm"]), {})[index] = -s["change_pct"]
    for p in a["practice"]:
        practice[label(p["arm"])] = p
    return learning, practice


def cell(out, name):
    one = out / name / "analysis.json"
    if one.exists():
        # One study with both policies' arms (`policy` the shipped AR3n, `teach` ar3n-teach).
        default_l, default_p = load(one)
        teach = (default_l.pop("teach"), default_p.pop("teach"))
    else:
        # Two studies on the same patients, ar3n-teach behind the second's `policy` arm.
        default_l, default_p = load(out / f"{name}-default" / "analysis.json")
        teach_l, teach_p = load(out / f"{name}-teach" / "analysis.json")
        teach = (teach_l["policy"], teach_p["policy"])
    arms = {k: (default_l[k], default_p[k]) for k in default_l}
    arms["AR3n"] = arms.pop("policy")
    rows = []
    idx = sorted(teach[0])
    for arm, (l, p) in arms.items():
        common = [i for i in idx if i in l]
        m, lo, hi = paired([teach[0][i] for i in common], [l[i] for i in common])
        rows.append(
            {
                "arm": arm,
                "learning": statistics.fmean(l.values()),
                "above_pct": p["above_ceiling_pct"],
                "force_rate": p["force_rate_rms_n_per_s"],
                "kappa_sq": p["kappa_change_sq_per_s"],
                "force_n": p["mean_force_n"],
                "d": m,
                "lo": lo,
                "hi": hi,
            }
        )
    t = {
        "learning": statistics.fmean(teach[0].values()),
        "above_pct": teach[1]["above_ceiling_pct"],
        "force_rate": teach[1]["force_rate_rms_n_per_s"],
        "kappa_sq": teach[1]["kappa_change_sq_per_s"],
        "force_n": teach[1]["mean_force_n"],
    }
    by = {r["arm"]: r for r in rows}
    dominates = {
        a: by[a]["lo"] > -MARGIN_PT
        and t["above_pct"] <= by[a]["above_pct"] + BURDEN_SLACK_PT
        and t["force_rate"] <= by[a]["force_rate"]
        for a in BANDS_AND_CONSTANTS
    }
    dominated_by = [
        r["arm"]
        for r in rows
        if r["hi"] < 0 and r["above_pct"] <= t["above_pct"] and r["force_rate"] <= t["force_rate"]
    ]
    goals = {
        "dominates_every_band_and_constant": all(dominates.values()),
        "dominates": dominates,
        "dominated_by": dominated_by,
        "non_inferior_to_none": by["none"]["lo"] > -MARGIN_PT and t["above_pct"] <= by["none"]["above_pct"] / 2,
        "better_than_ar3n": by["AR3n"]["lo"] > 0,
        "better_than_er": by["er"]["lo"] > 0,
    }
    return {"cell": name, "teach": t, "rows": rows, "goals": goals}


def plot(cells, path):
    """One panel per cell: learning against the force's roughness, the burden as colour."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"no matplotlib: {path} not drawn (pip install matplotlib)", file=sys.stderr)
        return
    rows = (len(cells) + 2) // 3
    fig, axes = plt.subplots(rows, 3, figsize=(15, 4.4 * rows), constrained_layout=True, squeeze=False)
    top = max(max(r["above_pct"] for r in c["rows"]) for c in cells) or 1.0
    for ax, c in zip(axes.flat, cells):
        pts = [(r["arm"], r["force_rate"], r["learning"], r["above_pct"]) for r in c["rows"]]
        t = c["teach"]
        pts.append(("ar3n-teach", t["force_rate"], t["learning"], t["above_pct"]))
        # Arms on the same spot (the skilled cohort's, which give no force) share one label.
        spots = {}
        for arm, x, y, b in pts:
            key = (round(max(x, 0.1), 1), round(y, 1), round(b, 1))
            spots.setdefault(key, []).append(arm)
        for (x, y, b), arms in spots.items():
            teach = "ar3n-teach" in arms
            ax.scatter(
                x,
                y,
                s=140 if teach else 60,
                c=[[min(b / top, 1.0), 0.2, 1.0 - min(b / top, 1.0)]],
                marker="*" if teach else "o",
                edgecolors="black",
                zorder=3,
            )
            ax.annotate(f"{', '.join(arms)} ({b:.1f} %)", (x, y), fontsize=7, xytext=(4, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_title(c["cell"])
        ax.set_xlabel("force rate of change, N/s rms (log; 0 drawn at 0.1)")
        ax.set_ylabel("learning: −(T1→T3 change), points")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(
        "Learning against smoothness, the time above the 1 cm ceiling in brackets (blue 0 %, red most); ★ ar3n-teach"
    )
    fig.savefig(path, dpi=80)
    print(f"figure: {path}", file=sys.stderr)


def main():
    out = Path(sys.argv[1])
    # The cells named after OUT (.ci/frontier-sensitivity's), or the nine of .ci/frontier.
    names = sys.argv[2:] or [f"{c}-{r}" for c in COHORTS for r in RESPONSES]
    cells = [cell(out, n) for n in names]
    md = [f"# The frontier (`.ci/{'frontier-sensitivity' if sys.argv[2:] else 'frontier'}`)", ""]
    for c in cells:
        t, g = c["teach"], c["goals"]
        md += [
            f"## {c['cell']}",
            "",
            f"ar3n-teach: learning {t['learning']:+.1f} points, {t['above_pct']:.1f} % of T2 above 1 cm, "
            f"force rate {t['force_rate']:.1f} N/s, Σ Δκ² {t['kappa_sq']:.4f}/s, force {t['force_n']:.3f} N",
            "",
            "| arm | learning (points) | T2 above 1 cm (%) | force rate (N/s) | Σ Δκ² per s | mean force (N) | teach − arm, paired (95 % CI) |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in c["rows"]:
            md.append(
                f"| {r['arm']} | {r['learning']:+.1f} | {r['above_pct']:.1f} | {r['force_rate']:.1f} | "
                f"{r['kappa_sq']:.4f} | {r['force_n']:.3f} | {r['d']:+.2f} [{r['lo']:+.2f}, {r['hi']:+.2f}] |"
            )
        md += [
            "",
            f"Goals: dominates every band and constant: {g['dominates_every_band_and_constant']} "
            f"({', '.join(a for a, ok in g['dominates'].items() if not ok) or 'all'} "
            f"{'not ' if not g['dominates_every_band_and_constant'] else ''}dominated); "
            f"dominated by: {', '.join(g['dominated_by']) or 'no arm'}; non-inferior to none (1 point, half its burden): "
            f"{g['non_inferior_to_none']}; better than AR3n: {g['better_than_ar3n']}; better than ER: {g['better_than_er']}",
            "",
        ]
    n = len(cells)
    count = lambda k: sum(c["goals"][k] for c in cells)
    md += [
        "## Summary",
        "",
        f"- dominates every ER band (0.3–0.9 cm) and constant: {count('dominates_every_band_and_constant')} of {n} cells "
        f"(the goal asks it of the typical cohort's)",
        f"- never dominated: {sum(not c['goals']['dominated_by'] for c in cells)} of {n} cells; "
        f"dominated by more than 0.1 point of learning in {sum(any(r['arm'] in c['goals']['dominated_by'] and r['d'] < -0.1 for r in c['rows']) for c in cells)}",
        f"- non-inferior to none with at most half its burden: {count('non_inferior_to_none')} of {n}",
        f"- resolved better than AR3n: {count('better_than_ar3n')} of {n}; than ER: {count('better_than_er')} of {n} "
        f"(the goal: both in at least three quarters)",
    ]
    (out / "frontier.md").write_text("\n".join(md) + "\n")
    plot(cells, out / "frontier.png")
    (out / "frontier.json").write_text(json.dumps(cells, indent=1))
    print("\n".join(md))


if __name__ == "__main__":
    main()
