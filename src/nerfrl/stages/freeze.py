"""Stage `freeze`: export a pretrained encoder (one checkpoint) for RL, with latent statistics.

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

VERSION = 1
INPUTS: dict[str, str] = {"pretrain": "pretrain"}
SUMMARY: tuple[str, ...] = ("checkpoint",)


@dataclass(frozen=True)
class Config:
    """Which checkpoint of the pretrain artifact to freeze."""

    checkpoint: str = "best"  # best | last | an epoch number, e.g. "30"
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)


PRESETS: dict[str, dict[str, object]] = {"tiny": {}, "paper": {"checkpoint": "best"}}


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Write encoder.pt (eval-mode state dict), encoder.json and latent_stats.npz; report the
    latents' spread and a linear probe of the keypoints (models.probe) on held-out episodes."""
    import numpy as np
    import torch

    from nerfrl.models import method_name
    from nerfrl.models.data import load
    from nerfrl.models.frozen import FrozenEncoder
    from nerfrl.models.probe import ridge_r2
    from nerfrl.models.train import load_checkpoint, resolve_device, set_threads

    set_threads()
    pre = Path(inputs["pretrain"])
    data_dir = Path(inputs["data"]) if "data" in inputs else None
    if data_dir is None:
        data_dir = Path(json.loads((pre / "data_ref.json").read_text())["data"])
    model, info, epoch = load_checkpoint(pre, cfg.checkpoint)
    encoder = model.encoder.eval()
    torch.save(encoder.state_dict(), out_dir / "encoder.pt")
    ds = load(data_dir)
    spec = {
        **{k: list(v) if isinstance(v, tuple) else v for k, v in asdict(ds.spec).items()},
        "cameras": ds.cameras[0].tolist(),
    }
    spec.pop("n")
    spec.pop("perturbed")
    method = method_name(info["encoder"], info["decoder"])
    meta = {
        "encoder": info["encoder"],
        "decoder": info["decoder"],
        "method": method,
        "kwargs": info["encoder_kwargs"],
        "spec": spec,
        "checkpoint": epoch,
        "dim": int(encoder.m_lat * encoder.k),
        "config": json.loads((pre / "config.json").read_text()),
    }
    (out_dir / "encoder.json").write_text(json.dumps(meta, indent=1))
    frozen = FrozenEncoder.load(out_dir, device=str(resolve_device(cfg.device)))
    z = frozen.encode(ds.images, ds.masks, ds.cameras)
    std = z.std(0)
    np.savez(out_dir / "latent_stats.npz", mean=z.mean(0), std=np.where(std > 1e-8, std, 1.0))
    probe = None if ds.keypoints is None else ridge_r2(z, ds.keypoints, ds.episode)
    return {"epoch": epoch, "dim": frozen.dim, "samples": len(z), "method": method,
            "latent_std_mean": float(std.mean()),
            "probe_r2": probe}  # fmt: skip
