"""Pool the runs.csv files of several `compare` outputs (committed under docs/results/ by the
studies, across machines whose stores are gone) into one set of figures and tables, as `compare`
draws them. A run is (env, method, seed); where two files hold the same run, the later file's
curve is kept and a line says so. `--only REGEX` pools the runs whose method matches, and
`--methods-of FILE` those whose method is in that runs.csv (one figure of a study's subset: the
rows at one encoder width, or the rows of one study call, with their seeds from every file).

    python experiments/pool_runs.py --out docs/results/door/table1 --at-steps 61440 \\
        --at-steps 122880 docs/results/door/table1/runs/*.csv
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from nerfrl.stages import compare


def pool(
    files: list[Path], only: str | None = None, methods: set[str] | None = None
) -> list[compare.Run]:
    """Every run of the files, one per (env, method, seed), the later file's where they meet;
    with `only`, those whose method the regular expression matches (anywhere in the name); with
    `methods`, those whose method is one of them."""
    runs: dict[tuple[str, str, int], compare.Run] = {}
    for path in files:
        for r in compare.read_runs(path):
            if only is not None and not re.search(only, r.method):
                continue
            if methods is not None and r.method not in methods:
                continue
            key = (r.env, r.method, r.seed)
            if key in runs:
                print(f"pool_runs: {path} replaces {key}", file=sys.stderr)
            runs[key] = r
    return list(runs.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--at-steps",
        type=int,
        action="append",
        default=[],
        help="a step of the IQM columns (repeat it, as for compare)",
    )
    ap.add_argument("--only", default=None, help="pool only methods matching this regex")
    ap.add_argument(
        "--methods-of", type=Path, default=None, help="pool only the methods of this runs.csv"
    )
    ap.add_argument("files", type=Path, nargs="+")
    args = ap.parse_args()
    methods = None
    if args.methods_of is not None:
        methods = {r.method for r in compare.read_runs(args.methods_of)}
    runs = pool(args.files, args.only, methods)
    if not runs:
        sys.exit(
            f"pool_runs: no run matches --only {args.only!r} and --methods-of {args.methods_of}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    compare.write_runs(args.out / "runs.csv", runs)
    print(compare.summarise(compare.Config(at_steps=tuple(args.at_steps)), runs, args.out))


if __name__ == "__main__":
    main()
