"""Stage `render`: images of one dataset sample decoded by a pretrained artifact, at the input
views and, for a decoder with a 3D field, on an orbit of novel views around the workspace centre
(each object alone, composed); optionally the representation report on that dataset.

The dataset is the pretrain's own, or the optional input "data": a dataset the encoder never saw
(another seed, another shape split), whose samples the report then scores all.

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from nerfrl.errors import ConfigError, check_fields

if TYPE_CHECKING:
    import numpy as np

    from nerfrl.models.data import Dataset

VERSION = 3  # bumped whenever one config would now build a different artifact
INPUTS: dict[str, str] = {"pretrain": "pretrain"}  # optional "data": a collect artifact
SUMMARY: tuple[str, ...] = ("sample", "orbit", "frames")


@dataclass(frozen=True)
class Config:
    """What to render."""

    checkpoint: str = "best"  # which of the pretrain's checkpoints: best | last | a kept epoch
    sample: int = 0  # dataset index
    views: tuple[int, ...] = ()  # input views to render (empty: all)
    orbit: bool = True  # also an orbit GIF of novel views
    frames: int = 24  # orbit frames
    mesh: bool = False  # also each object's surface (marching cubes), beside the true geometry
    mesh_res: int = 64  # marching-cubes grid points per axis over the workspace box
    mesh_level: float = 0.0  # surface density per metre (0: ln 2 / cell, 50% opacity per cell)
    geometry: int = 0  # held-out samples (one per episode) the geometric accuracy averages over
    report: int = 0  # held-out samples of the representation report (PSNRs over the mean image,
    # with a 3D field geometry on `geometry` of them: models.report.Reporter); 0: no report
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)

    LATE_FIELDS: ClassVar[frozenset[str]] = frozenset({"report"})

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("frames",),
            nonnegative=("sample", "views", "geometry", "mesh_level", "report"),
        )
        if self.mesh_res < 8:
            raise ConfigError(f"render: mesh_res = {self.mesh_res} is invalid; valid: >= 8")


PRESETS: dict[str, dict[str, object]] = {"tiny": {"frames": 4}, "cpu": {}, "paper": {}}


def orbit_cameras(camera, workspace, frames: int, res: tuple[int, int]):
    """`frames` look-at cameras on the circle through the first camera's centre around the
    vertical axis of the workspace centre, with its focal length. camera: [3, 4] -> [F, 3, 4]."""
    import torch

    from nerfrl.models import nerf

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


def check(cfg: Config, inputs: dict[str, Path]) -> None:
    """Before anything is built: a decoder that draws images (with a 3D field for an orbit, a
    mesh or geometry), and a sample and views the data has."""
    import zarr

    from nerfrl.models.checkpoints import checkpoint_epoch
    from nerfrl.models.decoders import DECODERS

    info = json.loads((Path(inputs["pretrain"]) / "model.json").read_text())
    cls = DECODERS[info["decoder"]].cls
    if (cfg.orbit or cfg.mesh or cfg.geometry) and not cls.has_field:
        fields = [k for k, d in DECODERS.items() if d.cls.has_field]
        raise ConfigError(
            f"render: orbit, mesh and geometry need a decoder with a 3D field "
            f"({', '.join(fields)}), this artifact has {info['decoder']!r}: set orbit = false"
        )
    if not cls.reconstructs:
        drawn = [k for k, d in DECODERS.items() if d.cls.reconstructs]
        raise ConfigError(
            f"render needs a decoder that draws images ({', '.join(drawn)}), "
            f"this artifact has {info['decoder']!r}"
        )
    checkpoint_epoch(Path(inputs["pretrain"]), cfg.checkpoint)  # one that exists
    images = zarr.open_group(data_of(inputs) / "data.zarr", mode="r")["images"]
    n, v = images.shape[:2]
    if not 0 <= cfg.sample < n:
        raise ConfigError(f"render: sample = {cfg.sample} is out of range; valid: 0..{n - 1}")
    if any(x >= v for x in cfg.views):
        raise ConfigError(f"render: views = {list(cfg.views)}; valid: 0..{v - 1}")


def data_of(inputs: dict[str, Path]) -> Path:
    """The dataset rendered: the input "data" where given, else the pretrain's own."""
    return Path(inputs.get("data", inputs["pretrain.data"]))


def held_out(ds: Dataset, pre: Path, other: bool) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) sample indices: the pretrain's own split of its dataset, or every
    sample of another dataset on both sides (its mean image is then its own)."""
    import numpy as np

    from nerfrl.models.data import split

    if other:
        every = np.arange(len(ds.episode))
        return every, every
    saved = json.loads((pre / "config.json").read_text())
    return split(ds.episode, saved["val_fraction"], saved["seed"])


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Write views.png (rows: input, composed, each object), orbit.gif/orbit.png and, with
    cfg.report, report.json."""
    import numpy as np
    import torch
    from PIL import Image

    from nerfrl.models.checkpoints import load_checkpoint
    from nerfrl.models.data import load, to_batch
    from nerfrl.models.device import resolve_device, set_threads

    set_threads()
    pre = Path(inputs["pretrain"])
    data_dir = data_of(inputs)
    device = resolve_device(cfg.device)
    model, _, epoch = load_checkpoint(pre, cfg.checkpoint)
    model = model.to(device)
    ds = load(data_dir)
    views = list(cfg.views) or list(range(ds.spec.views))
    batch = to_batch(ds, np.array([cfg.sample]), device)
    res = ds.spec.res

    def to_u8(x: torch.Tensor) -> np.ndarray:
        return (x.clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)

    dec = model.decoder
    with torch.no_grad():
        z = model.encoder(batch.images, batch.masks, batch.cameras)
        alone = dec.renders_objects and z.shape[1] > 1  # each object alone, too
        cams = batch.cameras[:, views]
        rows = [batch.target[0, views], dec.reconstruct(z, cams)[0]]
        rows += list(dec.render_objects(z, cams)[0]) if alone else []
        grid = to_u8(torch.cat([torch.cat(list(r), 1) for r in rows], 0))
        Image.fromarray(grid).save(out_dir / "views.png")
        n_frames = 0
        if cfg.orbit:
            cam0 = torch.from_numpy(ds.cameras[cfg.sample, 0])
            orbit = orbit_cameras(cam0, ds.spec.workspace, cfg.frames, res)
            orbit = orbit[None].to(device)
            parts = [dec.reconstruct(z, orbit)[0]]
            if alone:
                parts += list(dec.render_objects(z, orbit)[0])
            frames = to_u8(torch.cat(parts, 2))  # [F, H, W * (1 + m), 3]
            scale = max(1, 256 // res[0])
            imgs = [
                Image.fromarray(f).resize((f.shape[1] * scale, f.shape[0] * scale), Image.NEAREST)
                for f in frames
            ]
            imgs[0].save(
                out_dir / "orbit.gif", save_all=True, append_images=imgs[1:], duration=80, loop=0
            )
            Image.fromarray(np.concatenate(list(frames), 0)).save(out_dir / "orbit.png")
            n_frames = len(imgs)
    metrics = {"epoch": epoch, "views": len(views), "frames": n_frames, "objects": int(z.shape[1])}
    other = "data" in inputs
    if cfg.mesh:
        metrics |= meshes(cfg, model.decoder, model.encoder, ds, pre, out_dir, other)
    if cfg.report:
        from nerfrl.models.report import Reporter

        train, val = held_out(ds, pre, other)
        reporter = Reporter(ds, train, val, samples=cfg.report, geometry=cfg.geometry)
        report = reporter(model, device, probes=False)
        (out_dir / "report.json").write_text(json.dumps(report, indent=1))
        metrics |= {f"report_{k}": report[k] for k in REPORTED if k in report}
    return metrics


REPORTED = ("psnr_region", "mean_psnr_region", "psnr_region_gain", "psnr_full", "iou_mean")
"""The report's numbers a render artifact's metrics repeat as report_<name> (report.json holds
them all; a mesh's geometry keeps the unprefixed names)."""


def meshes(cfg: Config, decoder, encoder, ds, pre: Path, out_dir: Path, other: bool) -> dict:  # noqa: ANN001
    """Surfaces of the sample's latents (meshes/, mesh.png beside the truth) and the geometric
    accuracy of the sample and, given cfg.geometry, of that many held-out samples (`held_out`)."""
    import numpy as np
    import torch

    import nerfrl.envs
    from nerfrl.envs.geometry import ObjectGeometry, merged, sample_geometry
    from nerfrl.models import mesh
    from nerfrl.models.data import to_batch

    if ds.shape_params is None or ds.state is None or ds.keypoints is None:
        raise ConfigError("--mesh needs a dataset collected from an env (shapes, state, keypoints)")
    env = nerfrl.envs.make(ds.spec.env, views=ds.spec.views, res=ds.spec.res)
    objects = list(ds.spec.objects) if encoder.m_lat > 1 else ["scene"]

    def truth(i: int) -> dict[str, ObjectGeometry]:
        geo = sample_geometry(env, ds.shape_params[i], ds.state[i], ds.keypoints[i])
        return merged(geo) if len(objects) == 1 else geo

    @torch.no_grad()
    def latents(idx: np.ndarray) -> torch.Tensor:
        b = to_batch(ds, idx, next(decoder.parameters()).device)
        return encoder(b.images, b.masks, b.cameras).cpu()

    decoder = decoder.cpu()
    z = latents(np.array([cfg.sample]))
    level = cfg.mesh_level or None
    ex = mesh.extract(decoder, z[0], objects, cfg.mesh_res, level)
    listing = mesh.write_meshes(ex, out_dir / "meshes")
    gt = truth(cfg.sample)
    mesh.plot_meshes(ex, gt, ds.cameras[cfg.sample], ds.spec.res, out_dir / "mesh.png")
    out: dict[str, float | int] = {
        "watertight": sum(bool(m["watertight"]) for m in listing.values())
    }
    for name, surface in ex.objects.items():
        one = mesh.object_metrics(surface, gt[name], ex.grid)
        out |= {f"sample_{k}_{name}": v for k, v in one.items()}
    if cfg.geometry:
        _, val = held_out(ds, pre, other)
        kept = len(val) > 0  # a dataset of one episode holds none out: use its samples
        pool = val if kept else np.arange(len(ds.episode))
        first = np.unique(ds.episode[pool], return_index=True)[1]
        rest = np.setdiff1d(np.arange(len(pool)), first)  # more than one per episode if short
        idx = pool[np.sort(np.concatenate([first, rest])[: cfg.geometry])]
        report = mesh.geometry_report(
            decoder, latents(idx), [truth(int(i)) for i in idx], objects, cfg.mesh_res, level
        )
        (out_dir / "geometry.json").write_text(
            json.dumps(
                {
                    "samples": idx.tolist(),
                    "held_out": kept,
                    "mesh_res": cfg.mesh_res,
                    "level": ex.level,
                    **report,
                },
                indent=1,
            )
        )
        out |= {"geometry_samples": len(idx), **report}
    env.close()
    return out
