"""A study's results table (Table 1 at CPU scale): one row per method, joining the
representation table (its report and probes) with the pooled PPO summary (IQM and 95% interval
at each step, AUC), as markdown.

    python experiments/results_table.py docs/results/door/table1 --at-steps 61440 > table.md

Rows follow the summary's order; a method with no representation row (keypoints, random) shows
dashes there, an encoder with no PPO run is left out.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

STANDARDISED = " (standardised)"


def representation(path: Path) -> dict[str, list[str]]:
    """representation.md's cells by method name (its first column)."""
    rows = {}
    for line in path.read_text().splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows[cells[0]] = cells
    return rows


def report_cell(cells: list[str] | None) -> str:
    """The gain over the mean image (dB), a contrastive row's held-out top-1, or a dash."""
    if cells is None:
        return "-"
    return cells[4].split(" (")[0] if cells[4].startswith("top-1") else f"{cells[5]} dB"


def table(folder: Path, at_steps: list[int]) -> str:
    """The markdown table of folder's summary.csv joined with its representation.md (if any)."""
    md = folder / "representation.md"
    rep = representation(md) if md.exists() else {}
    steps = " | ".join(f"IQM at {s:,} (95% CI)" for s in at_steps)
    lines = [
        f"| method | seeds | report | probes (mlp R^2, other seed) | {steps} | AUC |",
        "| --- " * (5 + len(at_steps)) + "|",
    ]
    with (folder / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    several = len({row["env"] for row in rows}) > 1  # push beside push-single: name the env
    for row in rows:
        method = row["method"].removesuffix(STANDARDISED)
        cells = rep.get(method)
        probes = cells[7].split(" / ")[0] if cells else "-"
        iqm = " | ".join(
            f"{float(row[f'iqm_{s}']):.2f} [{float(row[f'iqm_{s}_low']):.2f}, "
            f"{float(row[f'iqm_{s}_high']):.2f}]"
            if row[f"iqm_{s}"] != "nan"
            else "-"
            for s in at_steps
        )
        name = f"{method} ({row['env']})" if several else method
        lines.append(
            f"| {name} | {len(row['seeds'].split())} | {report_cell(cells)} "
            f"| {probes} | {iqm} | {float(row['auc']):.2f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="holds summary.csv and representation.md")
    ap.add_argument("--at-steps", type=int, action="append", required=True)
    args = ap.parse_args()
    sys.stdout.write(table(args.folder, args.at_steps))


if __name__ == "__main__":
    main()
