"""Store overhead: resolving and reusing a cached artifact through the CLI, against bare Python
start-up and against importing the CLI, all measured in this run (best of several).

The reuse call should cost milliseconds beyond start-up: no torch or mujoco import, one lock,
one manifest read.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

from common import report

REPEATS = 7


def best_s(cmd: list[str], env: dict[str, str]) -> float:
    """Fastest wall time of `cmd` over REPEATS runs (it must succeed)."""
    times = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> int:
    with tempfile.TemporaryDirectory() as store:
        env = {**os.environ, "NERFRL_STORE": store}
        collect = [
            sys.executable,
            "-m",
            "nerfrl",
            "collect",
            "push",
            "--n",
            "4",
            "--res",
            "16",
            "--workers",
            "1",
        ]
        subprocess.run(collect, env=env, check=True, capture_output=True)  # build it once
        python = best_s([sys.executable, "-c", "pass"], env)
        imports = best_s([sys.executable, "-c", "import nerfrl.cli"], env)
        reuse = best_s(collect, env)
        ls = best_s([sys.executable, "-m", "nerfrl", "ls"], env)
    rows = [
        ("python -c pass", python),
        ("import nerfrl.cli", imports),
        ("nerfrl collect (reused)", reuse),
        ("nerfrl ls", ls),
    ]
    print(f"{'command':<26}{'ms':>8}{'x python':>10}")
    for name, s in rows:
        print(f"{name:<26}{1e3 * s:8.1f}{s / python:10.2f}")
    extra = reuse - imports
    print(f"reuse beyond importing the CLI: {1e3 * extra:.1f} ms")
    report(
        "store",
        {
            "python_ms": 1e3 * python,
            "import_cli_ms": 1e3 * imports,
            "reuse_ms": 1e3 * reuse,
            "ls_ms": 1e3 * ls,
            "reuse_over_python": reuse / python,
            "reuse_beyond_import_ms": 1e3 * extra,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
