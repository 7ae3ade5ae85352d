"""Run every benchmark script in this folder, merge their numbers into benchmarks/results.json;
exit non-zero if any floor fails.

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


def main() -> int:
    scripts = sorted(HERE.glob("bench_*.py"))
    failed = []
    results: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "NERFRL_BENCH_OUT": out}
        for script in scripts:
            print(f"\n=== {script.name}", flush=True)
            if subprocess.run([sys.executable, str(script)], env=env).returncode != 0:
                failed.append(script.name)
        for f in sorted(Path(out).glob("*.json")):
            results[f.stem] = json.loads(f.read_text())
    results["failed"] = failed
    (HERE / "results.json").write_text(json.dumps(results, indent=1))
    print(f"\nwrote {HERE / 'results.json'}")
    print(
        f"\n{len(scripts) - len(failed)} passed, {len(failed)} failed"
        + (f": {', '.join(failed)}" if failed else "")
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
