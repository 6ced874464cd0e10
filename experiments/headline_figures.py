"""The headline figure of finished run folders, drawn again from their trials.csv into a figures
folder, and the paired differences it shows as a markdown table.

  python experiments/headline_figures.py RUN_FOLDER ... [--figures experiments/figures]
                                         [--md experiments/results/headline_figures.md]

Each folder is one written by ``jaxtele run`` (it holds the same figure as ``headline.png``): the
figure is ``jaxtele.engine.report.headline`` of ``jaxtele.engine.report.headline_data`` of its trials.csv, saved
as ``headline_<experiment>.png``; the table lists, per comparison, each group's paired difference to
the reference group (mean [95 % t-interval]) for completion time, path length and success, with
the run's command line, trials, machine, date and commit from its results.json.
"""

from __future__ import annotations

import argparse
import os
import sys

from jaxtele.engine import report, results


def table(doc: dict, blocks: list) -> str:
    """Markdown: one row per non-reference group, its paired differences to the reference."""
    keys = [
        (k, label, unit)
        for k, label, unit in report.OUTCOMES
        if all(k in g["outcomes"] for b in blocks for g in b["groups"])
    ]
    head = " | ".join(f"Δ {label} [{'pp' if k == 'success' else unit}]" for k, label, unit in keys)
    lines = [f"| group - reference | {head} |", "| --- |" + " ---: |" * len(keys)]
    for b in blocks:
        for g in b["groups"][1:]:
            cells = []
            for k, _, _ in keys:
                d = g["outcomes"][k]["diff"]
                s = 100.0 if k == "success" else 1.0
                cells.append(
                    report.format_interval(s * d["mean"], s * d["ci_low"], s * d["ci_high"], 1 if k == "success" else 3)
                )
            lines.append(f"| {g['name']} - {b['reference']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def provenance_line(doc: dict) -> str:
    p = doc.get("provenance", {})
    git = p.get("git") or {}
    argv = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(p.get("argv", [])))
    return (
        f"`{argv}` ({doc.get('n_trials')} trials per group, {doc.get('physics')} physics, "
        f"{doc.get('device', {}).get('platform')}; {p.get('created', doc.get('created'))}; commit "
        f"{str(git.get('commit'))[:7]}{' + uncommitted changes' if git.get('dirty') else ''})"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", help="run folders written by `jaxtele run`")
    ap.add_argument("--figures", default="experiments/figures", help="where the figures go (default: %(default)s)")
    ap.add_argument("--md", default=None, help="also write the tables to this markdown file")
    args = ap.parse_args(argv)
    os.makedirs(args.figures, exist_ok=True)
    out = []
    for folder in args.folders:
        doc = results.load(folder).doc
        blocks = report.headline_data(report.read_trials(os.path.join(folder, doc["trials_csv"])))
        if not blocks:
            print(f"{folder}: no group with a completion time; skipped", file=sys.stderr)
            continue
        path = os.path.join(args.figures, f"headline_{doc['experiment']}.png")
        report.headline(blocks, doc["experiment"], path)
        out.append(
            f"### {doc['experiment']}\n\n{provenance_line(doc)}\n\n![{doc['experiment']}](../figures/"
            f"{os.path.basename(path)})\n\n{table(doc, blocks)}\n"
        )
        print(out[-1])
    if args.md:
        given = sys.argv[1:] if argv is None else list(argv)
        head = (
            f"# The headline figure of each run\n\nWritten by `python experiments/headline_figures.py "
            f"{' '.join(given)}`: each figure drawn again from its run folder's trials.csv (the same figure as the "
            f"folder's headline.png), each table the paired differences group - reference it shows (mean [95 % "
            f"t-interval]; success in percentage points). Under each heading: the command that ran the trials, "
            f"their size, physics and device, the time and the commit its results.json records.\n"
        )
        with open(args.md, "w") as f:
            f.write(head + "\n" + "\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
