"""What every benchmark script shares: where its numbers go.

`benchmarks/run.py` sets NERFRL_BENCH_OUT to a folder; each script calls `report(name, values)`
and the runner merges the files into `benchmarks/results.json`. Run alone, a script only prints.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def report(name: str, values: dict[str, Any]) -> None:
    """Hand this script's measured numbers (and floor verdicts) to the runner."""
    out = os.environ.get("NERFRL_BENCH_OUT")
    if out:
        Path(out, f"{name}.json").write_text(json.dumps(values, indent=1, default=float))
