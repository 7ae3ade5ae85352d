"""Speed floors of the representation models, measured against this machine in the same run.

    python benchmarks/bench_models.py [--device auto|cpu|cuda] [--repeats 5]

Rows: fp32 matmul rate (the reference); NeRF decoder forward+backward through the whole render
path (rays, box clipping, sampling, one MLP call for all objects of all scenes, composition,
volume rendering), counting only the MLP's matmul FLOPs; image-encoder and field-encoder
latency per 4-view, 2-object 64x64 observation, batched 16 at a time; the `cpu` field encoder
(grid 16, 16 2D features) through FrozenEncoder.encode, 2 observations a call on one core (PPO's
case), the median over a few seconds. Floors: decoder >= 35% of the matmul rate; image encoder
<= 7 ms, cpu field encoder <= 10 ms per observation on CPU. Exit status 1 if one fails.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable

import torch
from common import report

from nerfrl import stages
from nerfrl.models import nerf
from nerfrl.models.decoders.nerf import NerfDecoder
from nerfrl.models.device import resolve_device, set_threads
from nerfrl.models.encoders.field import FieldEncoder
from nerfrl.models.encoders.image import ImageEncoder
from nerfrl.models.frozen import FrozenEncoder

WORKSPACE = [[-0.25, -0.25, 0.0], [0.25, 0.25, 0.5]]
_CPU = stages.load("pretrain").make_config("cpu", env="door", encoder="field")
FIELD_CPU = {"grid": _CPU.grid, "features": _CPU.field_features}
"""The `cpu` preset's field encoder (docs/speed.md has the grid / width sweep behind it)."""


def best_time(fn: Callable[[], object], device: torch.device, repeats: int) -> float:
    """Fastest of `repeats` timed calls after one warm-up (seconds); robust on a shared machine."""
    fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return min(times)


def matmul_rate(device: torch.device, repeats: int) -> float:
    """fp32 GFLOP/s of a square matmul large enough to reach the machine's peak."""
    n = 4096 if device.type == "cuda" else 1024
    a, b = torch.rand(n, n, device=device), torch.rand(n, n, device=device)
    return 2 * n**3 / best_time(lambda: a @ b, device, repeats) / 1e9


def observation(n: int, device: torch.device) -> tuple[torch.Tensor, ...]:
    """n random 4-view, 2-object 64x64 observations with cameras around the workspace."""
    centre = torch.tensor([0.0, 0.0, 0.25])
    cams = torch.stack(
        [
            nerf.look_at(
                centre
                + torch.tensor(
                    [1.2 * torch.cos(torch.tensor(a)), 1.2 * torch.sin(torch.tensor(a)), 0.6]
                ),
                centre,
                140.0,
                (64, 64),
            )
            for a in (0.3, 1.9, 3.4, 5.0)
        ]
    )
    images = torch.rand(n, 4, 64, 64, 3, device=device)
    masks = (torch.rand(n, 4, 2, 64, 64, device=device) > 0.7).float()
    return images, masks, cams.expand(n, 4, 3, 4).contiguous().to(device)


def decoder_rate(device: torch.device, repeats: int) -> tuple[float, int]:
    """Forward+backward GFLOP/s of the NeRF decoder (MLP matmul FLOPs only) and the row count."""
    scenes, objects = 3, 2
    rays, samples = (1024, 100) if device.type == "cuda" else (128, 32)
    cfg = stages.load("pretrain").make_config(None, rays=rays, samples=samples)
    dec = NerfDecoder(64, (64, 64), WORKSPACE, cfg).to(device)
    _, _, cams = observation(scenes, device)
    z = torch.randn(scenes, objects, 64, device=device, requires_grad=True)
    pix = torch.rand(scenes, rays, 2, device=device) * 16 + 24  # towards the workspace centre
    origins, dirs = nerf.camera_rays(cams[:, 0], pix)

    def step() -> None:
        dec.render_rays(z, origins, dirs, perturb=True)[0].square().mean().backward()

    rows = scenes * objects * rays * samples
    f = dec.field
    first = 2 * f.inp.in_features * f.inp.out_features * rows  # no input gradient needed
    flops = 3 * f.flops(rows) - first  # forward 1x, backward 2x (weights + activations)
    return flops / best_time(step, device, repeats) / 1e9, rows


def encoder_ms(encoder: torch.nn.Module, device: torch.device, repeats: int) -> float:
    """Milliseconds per observation, 16 observations per call, eval + inference mode."""
    encoder = encoder.to(device).eval()
    obs = observation(16, device)

    def call() -> None:
        with torch.inference_mode():
            encoder(*obs)

    return best_time(call, device, repeats) / 16 * 1e3


def frozen_field_ms(device: torch.device, seconds: float = 3.0, batch: int = 2) -> float:
    """Milliseconds per observation of the FIELD_CPU encoder through FrozenEncoder.encode (uint8
    / bool numpy in), `batch` observations a call, on one core (encode uses every core of the
    process's affinity: pinned to one for the measurement); the median over `seconds`."""
    torch.manual_seed(0)
    frozen = FrozenEncoder(
        FieldEncoder(2, (64, 64), WORKSPACE, **FIELD_CPU), {"views": 4}, str(device)
    )
    images, masks, cams = observation(batch, torch.device("cpu"))
    obs = ((images * 255).byte().numpy(), (masks > 0.5).numpy(), cams.numpy())
    pinned = hasattr(os, "sched_setaffinity") and device.type == "cpu"
    cores = os.sched_getaffinity(0) if pinned else set()
    if pinned:
        os.sched_setaffinity(0, {max(cores)})
    try:
        for _ in range(3):
            frozen.encode(*obs)
        times, end = [], time.perf_counter() + seconds
        while time.perf_counter() < end:
            t = time.perf_counter()
            frozen.encode(*obs)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t)
    finally:
        if pinned:
            os.sched_setaffinity(0, cores)
    return statistics.median(times) / batch * 1e3


def measure(device: torch.device, repeats: int) -> dict[str, float]:
    """All four numbers at the current thread count."""
    torch.manual_seed(0)
    mm = matmul_rate(device, repeats)
    dec, rows = decoder_rate(device, repeats)
    img = encoder_ms(ImageEncoder(2, (64, 64), enc_res=32), device, repeats)
    fld = encoder_ms(FieldEncoder(2, (64, 64), WORKSPACE, grid=40), device, repeats)
    return {"matmul": mm, "decoder": dec, "rows": rows, "image": img, "field": fld}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    set_threads()
    device = resolve_device(args.device)
    cpu = device.type == "cpu"
    # On a shared CPU one thread often beats two spinning OpenMP workers: measure both.
    threads = sorted({1, torch.get_num_threads()}) if cpu else [torch.get_num_threads()]
    print(f"device: {device}, torch {torch.__version__}, cores usable: {threads[-1]}")
    print(f"{'threads':<8}{'measure':<44}{'value':>18}  {'floor':<15}ok")
    dec_ok, img_ok = False, not cpu
    results: dict[str, object] = {"device": str(device)}
    for t in threads:
        torch.set_num_threads(t)
        r = measure(device, args.repeats)
        results[f"threads_{t}"] = {**r, "decoder_share_of_matmul": r["decoder"] / r["matmul"]}
        share = r["decoder"] / r["matmul"]
        dec_ok |= share >= 0.35
        img_ok |= r["image"] <= 7.0
        rows = [
            ("fp32 matmul", f"{r['matmul']:9.1f} GFLOP/s", "reference", True),
            (
                f"NeRF decoder fwd+bwd ({r['rows']} rows)",
                f"{r['decoder']:9.1f} GFLOP/s",
                f"{100 * share:5.1f}% >= 35%",
                share >= 0.35,
            ),
            (
                "image encoder, 16 x (4 views x 2 obj) 64px",
                f"{r['image']:9.2f} ms/obs",
                "<= 7 ms (CPU)" if cpu else "reported",
                r["image"] <= 7.0 or not cpu,
            ),
            ("field encoder (40^3 grid), 16 obs", f"{r['field']:9.2f} ms/obs", "reported", True),
        ]
        for name, value, floor, ok in rows:
            print(f"{t:<8}{name:<44}{value:>18}  {floor:<15}{'yes' if ok else 'NO'}")
    fld = frozen_field_ms(device)
    fld_ok = fld <= 10.0 or not cpu
    name = f"cpu field enc. ({FIELD_CPU['grid']}^3, {FIELD_CPU['features']} f), frozen, 2 obs"
    floor = "<= 10 ms (CPU)" if cpu else "reported"
    print(f"{1:<8}{name:<44}{f'{fld:9.2f} ms/obs':>18}  {floor:<15}{'yes' if fld_ok else 'NO'}")
    results["frozen_field_cpu_ms"] = fld
    print(
        f"floors (best thread count): decoder {'ok' if dec_ok else 'FAILED'}, "
        f"image encoder {'ok' if img_ok else 'FAILED'}, "
        f"cpu field encoder {'ok' if fld_ok else 'FAILED'}"
    )
    report(
        "models",
        {**results, "decoder_floor_ok": dec_ok, "image_floor_ok": img_ok, "field_floor_ok": fld_ok},
    )
    return 0 if dec_ok and img_ok and fld_ok else 1


if __name__ == "__main__":
    sys.exit(main())
