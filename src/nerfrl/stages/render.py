"""Stage `render`: images of one dataset sample decoded by a NeRF-decoder artifact, at the input
views and on an orbit of novel views around the workspace centre (each object alone, composed).

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

VERSION = 1
INPUTS: dict[str, str] = {"pretrain": "pretrain"}
SUMMARY: tuple[str, ...] = ("sample", "orbit", "frames")


@dataclass(frozen=True)
class Config:
    """What to render."""

    sample: int = 0  # dataset index
    views: tuple[int, ...] = ()  # input views to render (empty: all)
    orbit: bool = True  # also an orbit GIF of novel views
    frames: int = 24  # orbit frames
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)


PRESETS: dict[str, dict[str, object]] = {"tiny": {"frames": 4}, "paper": {"frames": 24}}


def orbit_cameras(camera, workspace, frames: int, res: tuple[int, int]):
    """`frames` look-at cameras on the circle through the first camera's centre around the
    vertical axis of the workspace centre, with its focal length. camera: [3, 4] -> [F, 3, 4]."""
    import torch

    from nerfrl import nerf

    p = camera.double() / camera[2, :3].double().norm()
    m0, m2 = p[0, :3], p[2, :3]
    cx = float(m0 @ m2)
    focal = float((m0 - cx * m2).norm())
    centre_cam = -torch.linalg.inv(p[:, :3]) @ p[:, 3]
    ws = torch.tensor(workspace, dtype=torch.float64)
    target = ws.mean(0)
    rel = centre_cam - target
    radius, height = float(rel[:2].norm()), float(rel[2])
    start = math.atan2(float(rel[1]), float(rel[0]))
    cams = []
    for i in range(frames):
        a = start + 2 * math.pi * i / frames
        eye = target + torch.tensor([radius * math.cos(a), radius * math.sin(a), height])
        cams.append(nerf.look_at(eye, target, focal, res).float())
    return torch.stack(cams)


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Write views.png (rows: input, composed, each object) and orbit.gif/orbit.png."""
    import numpy as np
    import torch
    from PIL import Image

    from nerfrl.models.data import load, to_batch
    from nerfrl.models.decoders import DECODERS
    from nerfrl.models.train import load_checkpoint, resolve_device, set_threads

    set_threads()
    pre = Path(inputs["pretrain"])
    info = json.loads((pre / "model.json").read_text())
    if DECODERS[info["decoder"]].kind != "nerf":
        nerfs = [k for k, d in DECODERS.items() if d.kind == "nerf"]
        raise ValueError(f"render needs a NeRF decoder ({', '.join(nerfs)}), "
                         f"this artifact has {info['decoder']!r}")  # fmt: skip
    data_dir = Path(inputs["data"]) if "data" in inputs else None
    if data_dir is None:
        data_dir = Path(json.loads((pre / "data_ref.json").read_text())["data"])
    device = resolve_device(cfg.device)
    model, _, epoch = load_checkpoint(pre, "best")
    model = model.to(device)
    ds = load(data_dir)
    if not 0 <= cfg.sample < len(ds.images):
        raise ValueError(f"sample {cfg.sample} out of range; valid: 0..{len(ds.images) - 1}")
    views = list(cfg.views) or list(range(ds.spec.views))
    batch = to_batch(ds, np.array([cfg.sample]), device)
    res = ds.spec.res

    def to_u8(x: torch.Tensor) -> np.ndarray:
        return (x.clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)

    with torch.no_grad():
        z = model.encoder(batch.images, batch.masks, batch.cameras)
        cams = batch.cameras[:, views]
        rows = [batch.target[0, views], model.decoder.reconstruct(z, cams)[0]]
        rows += list(model.decoder.render_objects(z, cams)[0]) if z.shape[1] > 1 else []
        grid = to_u8(torch.cat([torch.cat(list(r), 1) for r in rows], 0))
        Image.fromarray(grid).save(out_dir / "views.png")
        n_frames = 0
        if cfg.orbit:
            cam0 = torch.from_numpy(ds.cameras[cfg.sample, 0])
            orbit = orbit_cameras(cam0, ds.spec.workspace, cfg.frames, res)
            orbit = orbit[None].to(device)
            parts = [model.decoder.reconstruct(z, orbit)[0]]
            if z.shape[1] > 1:
                parts += list(model.decoder.render_objects(z, orbit)[0])
            frames = to_u8(torch.cat(parts, 2))  # [F, H, W * (1 + m), 3]
            scale = max(1, 256 // res[0])
            imgs = [Image.fromarray(f).resize((f.shape[1] * scale, f.shape[0] * scale),
                                              Image.NEAREST) for f in frames]  # fmt: skip
            imgs[0].save(out_dir / "orbit.gif", save_all=True, append_images=imgs[1:],
                         duration=80, loop=0)  # fmt: skip
            Image.fromarray(np.concatenate(list(frames), 0)).save(out_dir / "orbit.png")
            n_frames = len(imgs)
    return {"epoch": epoch, "views": len(views), "frames": n_frames, "objects": int(z.shape[1])}
