"""A trained encoder, frozen for RL: numpy in, float32 latents out, deterministic."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from nerfrl.models import legacy
from nerfrl.models.encoders.resnet import fuse_batchnorm
from nerfrl.models.records import EncoderInfo


class FrozenEncoder:
    """Eval-mode encoder without gradients (BatchNorm folded into its convolutions, in place);
    `encode` maps raw observations to flat latents."""

    def __init__(self, encoder: nn.Module, spec: dict[str, Any], device: str = "cpu") -> None:
        self.device = torch.device(device)
        self.encoder = encoder.to(self.device).eval().requires_grad_(False)
        fuse_batchnorm(self.encoder)
        self.spec = spec
        self.dim = int(encoder.m_lat * encoder.k)
        self.threads: int | None = None  # None: every core this process may use

    @classmethod
    def load(cls, directory: Path, device: str = "cpu") -> FrozenEncoder:
        """From a `freeze` artifact: encoder.json (name, kwargs, spec) + encoder.pt (weights)."""
        directory = Path(directory)
        info = EncoderInfo.read(directory)
        encoder = legacy.stored_encoder(info.encoder, info.kwargs)
        state = torch.load(directory / "encoder.pt", map_location="cpu", weights_only=True)
        encoder.load_state_dict(state)
        return cls(encoder, info.spec, device)

    @torch.inference_mode()
    def encode(
        self, images: np.ndarray, masks: np.ndarray, cameras: np.ndarray, chunk: int = 64
    ) -> np.ndarray:
        """uint8 [N, V', H, W, 3], bool [N, V', m, H, W], float32 [N, V', 3, 4] -> float32 [N, D].

        Only the first `spec["views"]` views are used (extra perturbed views are ignored). On
        CPU the forward pass uses `threads` (default every core), whatever the caller's thread
        setting (PPO keeps its MLPs on one thread).
        """
        v = int(self.spec["views"])
        before = torch.get_num_threads()
        if self.device.type == "cpu":
            torch.set_num_threads(self.threads or len(os.sched_getaffinity(0)))
        try:
            return self._encode(images, masks, cameras, v, chunk)
        finally:
            torch.set_num_threads(before)

    def _encode(
        self, images: np.ndarray, masks: np.ndarray, cameras: np.ndarray, v: int, chunk: int
    ) -> np.ndarray:
        out = []
        for i in range(0, len(images), chunk):
            img = torch.from_numpy(np.ascontiguousarray(images[i : i + chunk, :v]))
            msk = torch.from_numpy(np.ascontiguousarray(masks[i : i + chunk, :v]))
            cam = torch.from_numpy(np.ascontiguousarray(cameras[i : i + chunk, :v], np.float32))
            z = self.encoder(
                img.to(self.device).float() / 255.0,
                msk.to(self.device).float(),
                cam.to(self.device),
            )
            out.append(z.flatten(1).float().cpu().numpy())
        return np.concatenate(out, 0) if out else np.zeros((0, self.dim), np.float32)


def reconstructor(
    pretrain_dir: Path, encoder_dir: Path
) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """For a frozen NeRF-decoder encoder: (flat latent [D], cameras [V,3,4]) -> uint8 [V,H,W,3],
    the views rendered by its pretrain artifact's decoder at the frozen checkpoint; else None."""
    from nerfrl.models.checkpoints import load_checkpoint
    from nerfrl.models.decoders import DECODERS

    info = EncoderInfo.read(encoder_dir)
    if info.decoder not in DECODERS or DECODERS[info.decoder].kind != "nerf":
        return None
    model, _, _ = load_checkpoint(pretrain_dir, str(info.checkpoint))
    m_lat, k = model.encoder.m_lat, model.encoder.k

    @torch.no_grad()
    def render(z: np.ndarray, cameras: np.ndarray) -> np.ndarray:
        zz = torch.from_numpy(z).reshape(1, m_lat, k)
        img = model.decoder.reconstruct(zz, torch.from_numpy(cameras)[None])[0]
        return (img.clamp(0, 1).numpy() * 255).round().astype(np.uint8)

    return render
