"""Time to quality: how many minutes of `pretrain --preset cpu` it takes, on this machine, for
NeRF-RL comp.+image to reconstruct a door dataset's held-out episodes better than the
dataset-mean image by `--target` dB in the loss region (read off its report curve after `--limit`
training minutes), and where its per-object MLP probes stand then. Reported as a ratio of the
`cpu` preset's 30-minute budget (the run itself decides the minutes; nothing is asserted about
absolute time). Exit 1 if the target is not reached within the limit.

    MUJOCO_GL=egl python benchmarks/bench_pretrain.py [--target 2] [--limit 12] [--n 2000]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import torch
from common import report

from nerfrl import stages
from nerfrl.stages import collect, pretrain

BUDGET = 30.0  # minutes the cpu preset is sized for (README)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", type=float, default=2.0, help="dB above the mean image")
    parser.add_argument("--limit", type=float, default=7.0, help="training minutes to run")
    parser.add_argument("--n", type=int, default=2000, help="door samples to train on")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as a pinned study job runs it: one core
    with tempfile.TemporaryDirectory() as d:
        data = Path(d) / "collect"
        collect.run(collect.Config(env="door", n=args.n, seed=0), {}, data)
        cfg = stages.load("pretrain").make_config(
            "cpu",
            env="door",
            epochs=1000,
            minutes=args.limit,
            report_every=100,
            checkpoints=(),
            device="cpu",
        )
        out = Path(d) / "pretrain"
        out.mkdir()
        pretrain.run(cfg, {"data": data}, out)
        rows = json.loads((out / "report.json").read_text())
    hit = next((r for r in rows if r.get("psnr_region_gain", -99) >= args.target), None)
    minutes = hit["train_minutes"] if hit else float("nan")
    last = hit or rows[-1]
    probes = {k: v for k, v in last.items() if k.startswith("mlp_") and "pusher" in k}
    print(
        f"door, cpu preset, one core: +{args.target:g} dB over the mean image after "
        f"{minutes:.1f} training minutes ({minutes / BUDGET:.2f} of the {BUDGET:g}-minute "
        f"budget); untrained {rows[0]['psnr_region_gain']:+.1f} dB; then "
        + ", ".join(f"{k} {v:.2f}" for k, v in probes.items())
    )
    report(
        "pretrain",
        {
            "target_db": args.target,
            "minutes_to_target": minutes,
            "ratio_of_budget": minutes / BUDGET,
            "curve": rows,
        },
    )
    return 0 if hit else 1


if __name__ == "__main__":
    sys.exit(main())
