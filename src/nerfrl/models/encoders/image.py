"""Per-image CNN encoder (paper eq. 6): ResNet-18 feature per masked view + camera."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from nerfrl.models.encoders.convnet import ConvNet
from nerfrl.models.encoders.resnet import ResNet18
from nerfrl.names import MERGES, POOLS

BACKBONES = {"resnet18": ResNet18, "convnet": ConvNet}


def normalise_cameras(cameras: Tensor, res: tuple[int, int]) -> Tensor:
    """Scale-free, resolution-free camera matrices for use as network input.

    cameras: [..., 3, 4] -> [..., 12]. Rows 0/1 are divided by the image size (pixels -> image
    fractions) and the whole matrix by the norm of its rotation's third row (P is defined up to
    scale), so entries are O(1) for any camera.
    """
    h, w = res
    scale = torch.tensor([1.0 / w, 1.0 / h, 1.0], device=cameras.device, dtype=cameras.dtype)
    p = cameras * scale[:, None]
    p = p / cameras[..., 2:3, :3].norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return p.flatten(-2)


def select_masks(masks: Tensor, compositional: bool, use_masks: bool) -> Tensor:
    """Per-object masks, or their union for global encoders, or all-ones when masks are unused.

    masks: [B, V, m, H, W] -> [B, V, m', H, W] float, m' = m (compositional) or 1.
    """
    masks = masks.float()
    if not use_masks:
        return torch.ones_like(masks[:, :, :1])
    return masks if compositional else masks.amax(2, keepdim=True)


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class ImageEncoder(nn.Module):
    """z_j = h_MLP(mean_i g_MLP(E_CNN(I^i o M^i_j), K^i)) for every object j (global: union mask).

    All objects x views x scenes go through one CNN call at `enc_res` pixels (0: the data's own
    resolution). `cnn`: resnet18 (the paper's) or convnet (four strided convolutions, the `cpu`
    preset's, `cnn_width` channels in its first layer). pool="mean" averages the CNN's last map
    over space; "flatten" (the authors') keeps it, so where an object sits in the image survives
    into the feature. BatchNorm by default for the ResNet: with GroupNorm the NeRF loss drove its
    last stages to a constant across scenes. merge="mean" averages the per-view features (the
    paper's eq. 6); "concat" joins them in view order (`n_views` of them) before h_MLP. Why: the
    features say where an object sits in each image, and for cameras around the scene the same
    world move goes left in one view and right in the opposite one, so their mean cancels it
    (see docs/representation.md); the camera matrix beside the features could undo that only
    once g_MLP learns to multiply by it.

    `cnn_input` and `features` are the steps an older encoder changes
    (`models.legacy.OlderImageEncoder`).
    """

    def __init__(
        self,
        objects: int,
        res: tuple[int, int] | list[int],
        latent: int = 64,
        compositional: bool = True,
        enc_res: int = 32,
        views: tuple[int, ...] | list[int] | None = None,
        use_masks: bool = True,
        hidden: int = 256,
        norm: str = "batch",
        cnn: str = "resnet18",
        pool: str = "mean",
        merge: str = "mean",
        n_views: int = 1,
        cnn_width: int = 32,
    ) -> None:
        super().__init__()
        if cnn not in BACKBONES:
            raise ValueError(f"unknown cnn {cnn!r}; valid: {', '.join(BACKBONES)}")
        if pool not in POOLS:
            raise ValueError(f"unknown pool {pool!r}; valid: {', '.join(POOLS)}")
        if merge not in MERGES:
            raise ValueError(f"unknown merge {merge!r}; valid: {', '.join(MERGES)}")
        self.res = (int(res[0]), int(res[1]))
        self.compositional = compositional
        self.use_masks = use_masks
        self.size = (enc_res, enc_res) if enc_res > 0 else self.res
        self.views = None if views is None else tuple(int(v) for v in views)
        self.m_lat = objects if compositional else 1
        self.k = latent if compositional else latent * objects
        self.pool, self.merge = pool, merge
        self.n_views = n_views if merge == "concat" else 1
        if cnn == "resnet18":
            self.cnn: nn.Module = ResNet18(norm=norm, pool="none")
        else:
            self.cnn = ConvNet(norm=norm, width=cnn_width)
        c, mh, mw = self.cnn.map_size(*self.size)
        feat = c if pool == "mean" else c * mh * mw
        self.g = mlp([feat + 12, hidden, hidden])
        self.h = mlp([hidden * self.n_views, hidden, self.k])

    def forward(self, images: Tensor, masks: Tensor, cameras: Tensor) -> Tensor:
        """images [B, V, H, W, 3] in [0, 1]; masks [B, V, m, H, W]; cameras [B, V, 3, 4]
        -> latents [B, m', k].
        """
        if self.views is not None:
            images, masks, cameras = (x[:, list(self.views)] for x in (images, masks, cameras))
        m = select_masks(masks, self.compositional, self.use_masks)
        b, v, mm, h, w = m.shape
        x = self.cnn_input(images, m, cameras)
        if (h, w) != self.size:
            x = F.interpolate(x, size=self.size, mode="area")
        feats = self.features(x.contiguous()).reshape(b, v, mm, -1)
        cams = normalise_cameras(cameras, self.res)[:, :, None].expand(b, v, mm, 12)
        per_view = self.g(torch.cat([feats, cams], -1))  # [B, V, m', hidden]
        if self.merge == "mean":
            return self.h(per_view.mean(1))
        if v != self.n_views:
            raise ValueError(f"a concat encoder of {self.n_views} views got {v}")
        return self.h(per_view.transpose(1, 2).flatten(2))

    def cnn_input(self, images: Tensor, masks: Tensor, cameras: Tensor) -> Tensor:
        """Each masked view, centred on 0: images [B, V, H, W, 3]; masks [B, V, m', H, W];
        cameras [B, V, 3, 4] (unused here) -> [B * V * m', 3, H, W]."""
        b, v, mm, h, w = masks.shape
        x = (images[:, :, None] * masks[..., None]).reshape(b * v * mm, h, w, 3)
        return x.permute(0, 3, 1, 2) - 0.5

    def features(self, x: Tensor) -> Tensor:
        """CNN inputs [N, C, h, w] -> features [N, F]: the CNN's last map pooled or flattened."""
        fmap = self.cnn(x)
        return fmap.mean((2, 3)) if self.pool == "mean" else fmap.flatten(1)
