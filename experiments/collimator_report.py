"""The collimator experiment's write-up (paper 002) from a ``jaxtele run collimator`` folder.

    jaxtele run collimator --out experiments/results/collimator_run --no-progress
    python experiments/collimator_report.py experiments/results/collimator_run/collimator \
        --md experiments/results/collimator.md --figures experiments/figures

Writes the markdown tables (the metric table per condition and location, Table II beside the
paper's, the HSC fighting table) and copies the Fig. 6 analogue to ``<figures>/collimator_fig6.png``.
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from jaxtele import report

PHASES = ("grasping", "removal", "replacing")


def fighting_table(res) -> str:
    lines = ["| location | fight_impulse (N m s) | fight_work (J) | assist_impulse (N m s) |", "| --- | ---: | ---: | ---: |"]
    for loc, row in res["fighting"].items():
        lines.append(f"| {loc} | " + " | ".join(report.format_stat(row[k]) for k in
                                                ("fight_impulse", "fight_work", "assist_impulse")) + " |")
    return "\n".join(lines)


def markdown(res) -> str:
    m = res["model"]
    return "\n\n".join([
        f"Run: seed {res['seed']}, {res['n_trials']} trials per condition and location (the same trials for "
        f"every one), physics {res['physics']}, {res['wall_seconds']:.0f} s wall on {res['device'].get('backend', '?')} "
        f"({res['created']}).",
        f"Model: {m.get('n_demos')} demonstrations at P0 ({100 * m.get('demo_success', 0):.0f} % completed), "
        f"{m.get('n_points')} poses within the kept radius, one skill Gaussian + the variant; Sigma_H = "
        f"diag{tuple(res['conditions']['sigma_h'])}, R_H = diag{tuple(res['conditions']['r_h'])}.",
        "### Per condition and location (mean [95 % CI])\n\n" + res["table"],
        "### Table II analogue: paired two-sided t-tests of the phase durations (p for P1, P2; mean "
        "difference shared control minus MAN)\n\n" + res["table_ii_markdown"],
        "### HSC: how much the operator fights the assistance (Table III question B)\n\n" + fighting_table(res),
    ])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="the run folder (holding results.json)")
    ap.add_argument("--md", default=None, help="write the markdown here (default: print)")
    ap.add_argument("--figures", default=None, help="copy the figure into this folder")
    a = ap.parse_args(argv)
    run = Path(a.run)
    res = json.loads((run / "results.json").read_text())
    text = markdown(res)
    if a.md:
        Path(a.md).write_text(text + "\n")
    else:
        print(text)
    if a.figures:
        Path(a.figures).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run / "fig6_phase_durations.png", Path(a.figures) / "collimator_fig6.png")


if __name__ == "__main__":
    main()
