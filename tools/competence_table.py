"""The competence table of results/competence/README.md, from a report's report.json (pemj report's competence part).

    python tools/competence_table.py results/competence/gantry-report/report.json
"""

from __future__ import annotations

import json
import sys


def main(path: str) -> int:
    competence = json.load(open(path))["competence"]
    budgets = list(competence["budgets"])
    first, second = budgets[0], budgets[1] if len(budgets) > 1 else None
    header = f"| method | n | IQM {first}, mm [95 % CI] |" + (f" IQM {second}, mm [95 % CI] (iteration) |" if second
                                                             else "") + " within 50 mm at the end |"
    print(header)
    print("|---|---|---|" + ("---|" if second else "") + "---|")
    rows = competence["budgets"][first]["iqm"]
    for name in sorted(rows, key=lambda n: rows[n]["iqm"]):
        e = rows[name]
        cells = [name, str(e["n"]), f"{e['iqm']:.1f} [{e['low']:.1f}, {e['high']:.1f}]"]
        if second:
            s = competence["budgets"][second]["iqm"][name]
            used = competence["budgets"][second].get("iterations_used", {}).get(name)
            cells.append(f"{s['iqm']:.1f} [{s['low']:.1f}, {s['high']:.1f}]" + (f" ({used:,.0f})" if used else ""))
        share = competence["budgets"][first].get("within_50mm", {}).get(name)
        cells.append(f"{100 * share:.0f} %" if share is not None else "")
        print("| " + " | ".join(cells) + " |")
    for label in budgets:
        print(f"\nClaims {label}:")
        for claim in competence["budgets"][label]["claims"]:
            parts = "; ".join(f"{p['comparison']} {p['difference']:+.1f} mm, p(Holm) {p['p_holm']:.3g}"
                              for p in claim["details"])
            print(f"- {claim['claim']}: **{claim['verdict']}** ({parts})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
