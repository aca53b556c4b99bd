#!/usr/bin/env python3
"""Summarises .ci/course-fading's courses: per learning response and assistance, over the
patients, the mean weekly rates of the unassisted error and of the assistance (with a
t interval over the patients), the mean burden, the last session's unassisted error, and how
many courses met Emken et al. 2007's condition (the assistance fading faster than the
error). Writes course-fading.md and course-fading.json into OUT."""
import json
import math
import statistics
import sys
from pathlib import Path

from tstats import mean_ci


def main(out, assistances):
    out = Path(out)
    rows = []
    for response in ["saturating", "linear", "challenge-point"]:
        for a in assistances.split():
            cell = out / f"{response}-{a.replace(':', '_')}"
            progs = [json.loads(p.read_text()) for p in sorted(cell.glob("*/progress.json"))]
            fad = [p["fading"] for p in progs if p.get("fading")]
            if not fad:
                raise SystemExit(f"{cell}: no course with a fading figure")
            e_idx = next(i for i, t in enumerate(progs[0]["trends"]) if t["measure"]["key"] == "error_cm")
            last = [p["sessions"][-1]["values"][e_idx] for p in progs]
            err, err_ci = mean_ci([f["error_pct_per_week"] for f in fad])
            ast, ast_ci = mean_ci([f["assistance_pct_per_week"] for f in fad])
            rows.append({
                "response": response, "assistance": a, "courses": len(fad),
                "error_pct_per_week": err, "error_ci95": err_ci,
                "assistance_pct_per_week": ast, "assistance_ci95": ast_ci,
                "burden_pct": statistics.fmean(f["burden_pct"] for f in fad),
                "final_error_cm": statistics.fmean(last),
                "emken_met": sum(f["assistance_fades_faster"] for f in fad),
            })
    (out / "course-fading.json").write_text(json.dumps(rows, indent=1))
    md = ["| learning response | assistance | courses | unassisted error, %/week [95 % CI] "
          "| assistance, %/week [95 % CI] | burden (time > 1 cm), % | last session's error, cm "
          "| Emken's condition met |", "|" + " --- |" * 8]
    for r in rows:
        md.append(
            f"| {r['response']} | {r['assistance']} | {r['courses']} "
            f"| {r['error_pct_per_week']:+.1f} [{r['error_ci95'][0]:+.1f}, {r['error_ci95'][1]:+.1f}] "
            f"| {r['assistance_pct_per_week']:+.1f} [{r['assistance_ci95'][0]:+.1f}, {r['assistance_ci95'][1]:+.1f}] "
            f"| {r['burden_pct']:.2f} | {r['final_error_cm']:.3f} | {r['emken_met']}/{r['courses']} |")
    (out / "course-fading.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
