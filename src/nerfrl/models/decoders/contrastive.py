"""Contrastive objectives: CURL (Laskin et al. 2020) and its multi-view, TCN-style variant."""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl.models.averaging import move_toward
from nerfrl.models.data import Batch
from nerfrl.models.decoders.base import Decoder


def random_crop(x: Tensor, pad: int) -> Tensor:
    """CURL's random crop, taken from the replicate-padded image so the size stays H x W
    (one crop per sample, shared by its views and masks). x: [B, ..., H, W, C] -> same shape."""
    b, h, w = x.shape[0], x.shape[-3], x.shape[-2]
    lead = x.shape[1:-3]
    flat = x.reshape(b, -1, h, w, x.shape[-1]).movedim(-1, 2).flatten(1, 2)  # [B, L*C, H, W]
    padded = F.pad(flat, (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b)).tolist()
    crops = torch.stack([padded[i, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(b)])
    return crops.reshape(b, -1, x.shape[-1], h, w).movedim(2, -1).reshape(b, *lead, h, w, -1)


class ContrastiveDecoder(Decoder):
    """InfoNCE with bilinear similarity q^T W k against a momentum (EMA) key encoder.

    q and k are layer-normalised (no parameters) before the bilinear form, as CURL's encoder
    ends in LayerNorm; W starts at I / sqrt(D), a temperature, instead of CURL's U(0, 1).

    `pairs="crop"` (CURL): query and key are two random crops of the same observation.
    `pairs="views"` (Multi-CURL): query and key are the same moment seen from different views
    (the perturbed views when the dataset has them, else two disjoint halves of the views);
    the other samples of the batch (other moments) are the negatives.
    """

    def __init__(
        self, encoder: nn.Module, dim: int, pairs: str, tau: float = 0.05, shift: float = 1 / 16
    ) -> None:
        super().__init__()
        self.pairs, self.tau, self.shift = pairs, tau, shift
        self.key_encoder = copy.deepcopy(encoder).requires_grad_(False)
        self.W = nn.Parameter(torch.eye(dim) / dim**0.5)

    def views(self, batch: Batch) -> tuple[tuple[Tensor, ...], tuple[Tensor, ...]]:
        """(query inputs, key inputs), each (images, masks, cameras)."""
        obs = (batch.images, batch.masks, batch.cameras)
        if self.pairs == "crop":
            both = [torch.cat([batch.images, batch.masks.movedim(2, -1)], -1) for _ in range(2)]
            pad = max(1, round(self.shift * batch.images.shape[-2]))  # 4 px at 64 px, as CURL
            crops = [random_crop(x, pad) for x in both]
            return tuple((c[..., :3], c[..., 3:].movedim(-1, 2), batch.cameras) for c in crops)  # type: ignore[return-value]
        if batch.perturbed_images is not None:
            pert = (batch.perturbed_images, batch.perturbed_masks, batch.perturbed_cameras)
            return obs, pert  # type: ignore[return-value]
        v = batch.images.shape[1]
        perm = torch.randperm(v)
        a, b = perm[: max(1, v // 2)], perm[max(1, v // 2) :]
        if len(b) == 0:
            b = a
        return tuple(x[:, a] for x in obs), tuple(x[:, b] for x in obs)

    def logits(self, encoder: nn.Module, batch: Batch) -> Tensor:
        """[B, B] bilinear similarities, row-max subtracted; the diagonal holds the positives."""
        q_in, k_in = self.views(batch)
        q = F.layer_norm(encoder(*q_in).flatten(1), (self.W.shape[0],))
        with torch.no_grad():
            k = F.layer_norm(self.key_encoder(*k_in).flatten(1), (self.W.shape[0],))
        logits = q @ self.W @ k.T
        return logits - logits.amax(1, keepdim=True).detach()

    def loss(self, encoder: nn.Module, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """InfoNCE: cross-entropy of each query against its own key among the batch."""
        logits = self.logits(encoder, batch).float()
        labels = torch.arange(logits.shape[0], device=logits.device)
        loss = F.cross_entropy(logits, labels)
        acc = (logits.argmax(1) == labels).float().mean()
        return loss, {"infonce": float(loss.detach()), "accuracy": float(acc)}

    def after_step(self, encoder: nn.Module) -> None:
        """Momentum update of the key encoder (CURL: encoder_tau = 0.05); buffers are copied."""
        move_toward(self.key_encoder, encoder, self.tau)
