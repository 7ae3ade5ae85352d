"""Training that streams its dataset from Zarr: memory bounded by the chunk cache, not by the
dataset, at nearly the in-memory loader's speed.

- speed: the `cpu` preset's NeRF-RL comp.+image on a door dataset at the paper's 150x200 that
  fits in memory (`--small` samples), the same training batches read in memory and streamed
  (one run, alternating blocks of steps): ratio of steps/s, floor 0.8. The `cpu` preset's steps
  are the short ones, where reading a batch weighs most.
- memory: a `--n`-sample door dataset at 150x200 (collected into the store once, reused after;
  $NERFRL_STORE or ./artifacts), each in its own process: one epoch of training batches read
  through the streaming loader, and `--steps` training steps of the paper architecture
  streamed, and of the `cpu` preset; beside them the paper architecture's steps on the small
  dataset held in memory (what the model alone takes). Peak resident memory of each against the
  dataset's uncompressed size; floor: the streamed paper-architecture run under 4 GB, or within
  the cache size of the model alone where the model alone takes more.

    MUJOCO_GL=egl python benchmarks/bench_stream.py [--n 20000] [--small 512] [--steps 3]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from common import report

from nerfrl import stages
from nerfrl.models import build_model
from nerfrl.models.data import big_bytes, epoch_batches, load, prefetch, split, to_batch
from nerfrl.store import Store, resolve_root

CACHE_MB = 1024.0
LIMIT_GB = 4.0


def dataset(n: int) -> Path:
    """A door dataset at 150x200 in the store (built once)."""
    st = stages.load("collect")
    cfg = st.make_config(None, env="door", n=n, res=(150, 200), seed=0, workers=2)
    return Path(st.run(Store(resolve_root()), cfg, {}).artifact.path)


def model_and_batches(data: Path, preset: str, loader: str, build: bool = True):
    """(dataset, model, optimiser, one epoch of training batches) as pretrain sets them up."""
    cfg = stages.load("pretrain").make_config(preset, env="door", device="cpu")
    ds = load(data, loader, CACHE_MB)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, ds.spec) if build else None
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr) if model else None
    train_idx, _ = split(ds.episode, cfg.val_fraction, cfg.seed)
    batches = epoch_batches(train_idx, cfg.batch, np.random.default_rng(cfg.seed))
    return ds, model, opt, batches


def steps(model, opt, ds, batches) -> float:
    """Train on `batches` as pretrain does (prefetched); seconds taken."""
    t = time.perf_counter()
    for _, batch in prefetch(batches, lambda idx: to_batch(ds, idx)):
        loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return time.perf_counter() - t


def child(kind: str, data: Path, k: int) -> None:
    """One memory measurement in this process; prints a JSON line."""
    torch.set_num_threads(2)
    if kind == "epoch":  # every training batch of one epoch, read through the stream
        ds, _, _, batches = model_and_batches(data, "paper", "stream", build=False)
        t = time.perf_counter()
        for _ in prefetch(batches, lambda idx: to_batch(ds, idx)):
            pass
        out = {"seconds": time.perf_counter() - t, "batches": len(batches)}
    else:  # k training steps of a preset ("paper:stream", "cpu:memory", ...)
        preset, loader = kind.split(":")
        ds, model, opt, batches = model_and_batches(data, preset, loader)
        out = {"seconds_per_step": steps(model, opt, ds, batches[:k]) / k}
    if ds.cache is not None:
        out["cache_peak_mb"] = ds.cache.peak_bytes / 2**20
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(json.dumps(out))


def measure(kind: str, data: Path, k: int) -> dict:
    cmd = [sys.executable, __file__, "--child", kind, "--data", str(data), "--steps", str(k)]
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20000, help="samples of the big dataset")
    p.add_argument("--small", type=int, default=512, help="samples of the dataset that fits")
    p.add_argument("--steps", type=int, default=3, help="paper-architecture steps measured")
    p.add_argument("--speed-steps", type=int, default=40, help="cpu-preset steps per loader")
    p.add_argument("--child")
    p.add_argument("--data", type=Path)
    a = p.parse_args()
    if a.child:
        child(a.child, a.data, a.steps)
        return 0
    small, big = dataset(a.small), dataset(a.n)

    torch.set_num_threads(1)
    timing = {"memory": 0.0, "stream": 0.0}
    runs = {how: model_and_batches(small, "cpu", how) for how in timing}
    block = 10
    for i in range(0, a.speed_steps, block):  # alternate, so both see the same machine
        for how, (ds, model, opt, batches) in runs.items():
            timing[how] += steps(model, opt, ds, batches[i : i + block])
    ratio = timing["memory"] / timing["stream"]
    print(
        f"cpu preset, door 150x200, {a.speed_steps} steps each, one core: in memory "
        f"{a.speed_steps / timing['memory']:.2f} steps/s, streamed "
        f"{a.speed_steps / timing['stream']:.2f} steps/s: ratio {ratio:.2f} (floor 0.8)"
    )

    gb = big_bytes(big) / 2**30
    epoch = measure("epoch", big, a.steps)
    streamed = measure("paper:stream", big, a.steps)
    alone = measure("paper:memory", small, a.steps)
    cpu = measure("cpu:stream", big, a.steps)
    print(f"door {a.n} x 4 views at 150x200: {gb:.1f} GB uncompressed images and masks")
    print(
        f"  one epoch of batches streamed ({epoch['batches']} batches, {epoch['seconds']:.0f} s):"
        f" peak RSS {epoch['peak_rss_gb']:.2f} GB (cache peak {epoch['cache_peak_mb']:.0f} MB)"
    )
    print(
        f"  paper architecture, {a.steps} steps streamed: peak RSS "
        f"{streamed['peak_rss_gb']:.2f} GB, {streamed['seconds_per_step']:.1f} s/step; the same"
        f" on {a.small} samples in memory: {alone['peak_rss_gb']:.2f} GB"
    )
    print(
        f"  cpu preset, {a.steps} steps streamed: peak RSS {cpu['peak_rss_gb']:.2f} GB, "
        f"{cpu['seconds_per_step']:.1f} s/step"
    )
    ok_speed = ratio >= 0.8
    ok_memory = streamed["peak_rss_gb"] < max(LIMIT_GB, alone["peak_rss_gb"] + CACHE_MB / 1024)
    report(
        "stream",
        {
            "dataset_gb": gb,
            "n": a.n,
            "speed_ratio": ratio,
            "speed_ok": ok_speed,
            "epoch": epoch,
            "paper_streamed": streamed,
            "paper_in_memory_small": alone,
            "cpu_streamed": cpu,
            "memory_ok": ok_memory,
        },
    )
    return 0 if ok_speed and ok_memory else 1


if __name__ == "__main__":
    sys.exit(main())
