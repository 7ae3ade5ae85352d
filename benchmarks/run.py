"""Run every benchmark script in this folder (or those named: `run.py mesh rl`), merge their
numbers into benchmarks/results.json; exit non-zero if any floor fails.

Each script measures its subject and a baseline in the same run and reports ratios, because these
machines are shared and noisy: absolute times mean little, ratios measured together do.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent


def main(names: list[str]) -> int:
    every = sorted(HERE.glob("bench_*.py"))
    scripts = [s for s in every if not names or s.stem.removeprefix("bench_") in names]
    unknown = set(names) - {s.stem.removeprefix("bench_") for s in every}
    if unknown:
        valid = ", ".join(s.stem.removeprefix("bench_") for s in every)
        print(f"unknown benchmark {', '.join(sorted(unknown))}; valid: {valid}", file=sys.stderr)
        return 2
    failed = []
    path = HERE / "results.json"
    kept = json.loads(path.read_text()) if names and path.exists() else {}
    results: dict[str, object] = {k: v for k, v in kept.items() if k != "failed"}
    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "NERFRL_BENCH_OUT": out}
        for script in scripts:
            print(f"\n=== {script.name}", flush=True)
            if subprocess.run([sys.executable, str(script)], env=env).returncode != 0:
                failed.append(script.name)
        for f in sorted(Path(out).glob("*.json")):
            results[f.stem] = json.loads(f.read_text())
    rerun = {s.name for s in scripts}
    results["failed"] = sorted(set(kept.get("failed", [])) - rerun | set(failed))
    path.write_text(json.dumps(results, indent=1))
    print(f"\nwrote {path}")
    print(
        f"\n{len(scripts) - len(failed)} passed, {len(failed)} failed"
        + (f": {', '.join(failed)}" if failed else "")
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
