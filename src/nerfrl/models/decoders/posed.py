"""A field that each object's latent places in the scene: the latent names a rigid pose (R, t),
and the inner field (MLP or tri-plane) reads points in that object's own frame, R^T (x - t).

Why: without it the field has to learn, for every latent, where in the box an object's density
goes; a 2-pixel end-effector then renders as a blurred streak, the MSE-optimal hedge. With a
pose, moving an object is a change of coordinates the field does not have to learn, its shape is
learned once in the object's frame, and the latent must carry the pose explicitly (the encoder
is trained through it, so where things are is what the latent is pushed to know).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F


def rotation_6d(r: Tensor) -> Tensor:
    """Rotation matrices from two 3-vectors by Gram-Schmidt (Zhou et al. 2019, a continuous
    parameterisation): r [..., 6] -> [..., 3, 3], columns the orthonormal frame."""
    a = F.normalize(r[..., :3], dim=-1)
    b = F.normalize(r[..., 3:] - (a * r[..., 3:]).sum(-1, keepdim=True) * a, dim=-1)
    return torch.stack([a, b, torch.cross(a, b, dim=-1)], -1)


class PosedField(nn.Module):
    """Wraps a field f(x, z): z -> (t, R) by a linear head (identity pose at initialisation),
    then f(A^-1 R^T (x_iso - t), z) per object. x_iso is x in the box's frame scaled by its
    largest half-extent, so the rotation is rigid in the world even for a box that is not a cube;
    A (the box's half-extents over the largest) stretches the object's frame back to [-1, 1] on
    every axis, so at the identity pose a tri-plane reads its whole grid, not the middle part
    (older artifacts' frames lack A: `models.legacy.UnstretchedPosedField`)."""

    def __init__(self, inner: nn.Module, latent: int, aspect: Tensor) -> None:
        super().__init__()
        self.inner = inner
        self.head = nn.Linear(latent, 9)
        with torch.no_grad():
            self.head.weight.mul_(0.1)
            self.head.bias.copy_(torch.tensor([0.0, 0, 0, 1, 0, 0, 0, 1, 0]))
        self.register_buffer("aspect", aspect)  # half-extents / the largest half-extent

    def pose(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """z [B, m, k] -> t [B, m, 3] (box-normalised) and R [B, m, 3, 3]."""
        out = self.head(z)
        return out[..., :3], rotation_6d(out[..., 3:])

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x: [B, P, 3] normalised to [-1, 1]; z: [B, m, k] -> sigma [B, m, P], rgb [B, m, P, 3]."""
        t, rot = self.pose(z)
        iso = (x * self.aspect)[:, None]  # [B, 1, P, 3]
        local = torch.einsum("bmpi,bmij->bmpj", iso - t[:, :, None], rot)  # R^T (x - t)
        return self.inner(self.stretch(local), z)

    def stretch(self, local: Tensor) -> Tensor:
        """A^-1: the object's frame stretched back to [-1, 1] on every axis of the box."""
        return local / self.aspect
