"""Mesh extraction cost: one sample's meshes (every object and the composed scene) from a NeRF
decoder, against one decoder forward over the same grid points, measured in the same run.

    python benchmarks/bench_mesh.py [--device auto|cpu|cuda] [--res 64] [--repeats 3]

The decoder is the `cpu` pretrain preset's field (width 128, depth 4, 4 frequencies, z in every
layer) with random weights on door's workspace, two objects. A random field has no surface at
the default level, so the level is set to the grid's 90th density percentile: about a tenth of
the box is solid, which gives marching cubes a surface to build. Reported, no floor: the ratio
says how much extraction adds to the forward it cannot avoid.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

import numpy as np
import torch
from common import report

from nerfrl import stages
from nerfrl.envs.door import DoorEnv
from nerfrl.models.decoders.nerf import NerfDecoder
from nerfrl.models.device import resolve_device, set_threads
from nerfrl.models.mesh import Grid, extract, field_values

OBJECTS = ("door", "pusher")
LATENT = 64


def best_s(fn: Callable[[], object], repeats: int) -> float:
    """Fastest of `repeats` timed calls after one warm-up (seconds)."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def measure(device: torch.device, res: int, repeats: int) -> dict[str, float]:
    """Seconds of one extraction and of one decoder forward over the res^3 grid."""
    torch.manual_seed(0)
    cfg = stages.load("pretrain").make_config("cpu", env="door")  # width 128, depth 4, ...
    decoder = (
        NerfDecoder(LATENT, (64, 64), [list(v) for v in DoorEnv.workspace], cfg).to(device).eval()
    )
    z = torch.randn(len(OBJECTS), LATENT, device=device)
    grid = Grid(decoder.lo.cpu().double().numpy(), decoder.hi.cpu().double().numpy(), res)
    sigma = field_values(decoder, z, grid.points)[0]
    level = float(np.quantile(sigma, 0.9))

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    forward = best_s(lambda: (field_values(decoder, z, grid.points), sync()), repeats)
    ex = extract(decoder, z, OBJECTS, res, level)
    whole = best_s(lambda: (extract(decoder, z, OBJECTS, res, level), sync()), repeats)
    return {
        "extract_s": whole,
        "forward_s": forward,
        "ratio": whole / forward,
        "faces": float(sum(len(s.mesh.faces) for s in ex.surfaces.values())),
        "points": float(res**3 * len(OBJECTS)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    set_threads()
    device = resolve_device(args.device)
    r = measure(device, args.res, args.repeats)
    print(
        f"device: {device}, threads: {torch.get_num_threads()}, grid {args.res}^3, "
        f"{len(OBJECTS)} objects, {int(r['faces'])} faces"
    )
    print(f"{'measure':<44}{'seconds':>10}")
    print(f"{'decoder forward over the grid':<44}{r['forward_s']:10.3f}")
    print(f"{'extraction (objects + composed, colours)':<44}{r['extract_s']:10.3f}")
    print(f"extraction / forward: {r['ratio']:.2f}x (reported)")
    report("mesh", {"device": str(device), "res": args.res, **r})
    return 0


if __name__ == "__main__":
    sys.exit(main())
