"""What artifacts of older versions need to load as the models they were, in one place:
`checkpoints.load_checkpoint` (pretrain artifacts) and `FrozenEncoder.load` (freeze artifacts)
build every model through here, so the current modules carry no code for older formats.

The older formats (the pretrain VERSION that changed each, where it is known):
- config.json without the decoder fields added since: `OLDER_DEFAULTS`;
- version 1: image encoders whose stored arguments name no `norm` (they used GroupNorm);
- versions 6-9: posed fields that read points in the unstretched frame (`stretched_pose_frame`);
- encoders of the options pretrain no longer offers, ray inputs and (version 7) keypoints
  (`OlderImageEncoder`);
- choices removed since: `balance` edges / colours (they only drew training rays, which a
  loaded model never does) and `condition` film (no field of this release holds its weights).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import torch
from torch import Tensor, nn

from nerfrl.errors import ConfigError
from nerfrl.models import nerf
from nerfrl.models.build import AutoEncoder, build_encoder
from nerfrl.models.config import ModelConfig
from nerfrl.models.decoders.posed import PosedField
from nerfrl.models.encoders.image import ImageEncoder, mlp
from nerfrl.models.encoders.resnet import ResNet18
from nerfrl.names import BALANCES

# Decoder fields older pretrain artifacts predate, with the values those artifacts were built
# with (the pretrain version that added them on each line). Encoders are rebuilt from the
# constructor arguments stored in model.json, so their fields need no defaults here.
OLDER_DEFAULTS: dict[str, Any] = {
    "condition": "input",
    "sigma_bias": -3.0,
    "rgb_bias": -3.0,
    "balance": "pixels",
    "mask_weight": 0.0,
    "embed": 0,  # version 3
    "field": "mlp",
    "plane_res": 32,
    "plane_channels": 16,  # version 5
    "pose": False,  # version 6
}


def model_config(saved: dict[str, Any]) -> ModelConfig:
    """The model config of an artifact's config.json, any version: the fields it predates at
    the values it was built with; a removed choice that shaped only training at one of this
    release's, one that shaped the weights a ConfigError."""
    values = {**OLDER_DEFAULTS, **saved}
    if values["condition"] == "film":
        raise ConfigError(
            "this artifact was trained with condition 'film', which this release removed "
            "(docs/representation.md, R2); an older nerfrl loads it"
        )
    if values["balance"] not in BALANCES:
        values["balance"] = "pixels"
    names = {f.name for f in fields(ModelConfig)}
    return ModelConfig(**{k: v for k, v in values.items() if k in names})


def stretched_pose_frame(saved: dict[str, Any]) -> bool:
    """Whether a posed artifact's field reads points in the frame stretched over the box, from
    its config.json: version 9 names its `pose_frame`; versions 6-8 predate the field and read
    the unstretched frame; from version 10 the Config has neither `pose_frame` nor
    `hierarchical` (which every earlier config.json holds), and the frame is stretched."""
    if "pose_frame" in saved:
        return saved["pose_frame"] == "box"
    return "hierarchical" not in saved


class UnstretchedPosedField(PosedField):
    """A posed field of versions 6-9 (but version 9's `pose_frame = "box"`): it reads points in
    the object's frame scaled by the box's largest half-extent, not stretched back to [-1, 1]."""

    def stretch(self, local: Tensor) -> Tensor:
        """The frame as these versions trained in it: unstretched."""
        return local


def adapt_decoder(model: AutoEncoder, saved: dict[str, Any]) -> None:
    """Give a freshly built model the decoder parts its artifact's version trained (in place,
    before its weights are loaded)."""
    field = getattr(model.decoder, "field", None)
    if isinstance(field, PosedField) and not stretched_pose_frame(saved):
        model.decoder.field = UnstretchedPosedField(
            field.inner, field.head.in_features, field.aspect
        )


def pixel_rays(cameras: Tensor, res: tuple[int, int]) -> Tensor:
    """Every pixel's world ray in Plücker coordinates (direction d, moment o x d): a pixel's place
    in the scene, not only in its image, for the CNN to read beside its colour.

    cameras: [B, V, 3, 4] -> [B, V, 6, H, W]."""
    h, w = res
    b, v = cameras.shape[:2]
    pix = nerf.pixel_centres(h, w, cameras.device).expand(b * v, -1, 2)
    origins, dirs = nerf.camera_rays(cameras.reshape(b * v, 3, 4).float(), pix)
    rays = torch.cat([dirs, torch.linalg.cross(origins, dirs)], -1)  # [B V, HW, 6]
    return rays.reshape(b, v, h, w, 6).permute(0, 1, 4, 2, 3)


def spatial_softargmax(logits: Tensor) -> Tensor:
    """Each channel's expected image position under its softmax over the map (a deep spatial
    autoencoder's keypoints, Finn et al. 2016): sub-cell positions a flattened map only implies.

    logits [N, K, h, w] -> [N, 2K]: x then y, each in [-1, 1]."""
    n, k, h, w = logits.shape
    p = logits.flatten(2).softmax(-1).reshape(n, k, h, w)
    xs = torch.linspace(-1.0, 1.0, w, device=logits.device, dtype=p.dtype)
    ys = torch.linspace(-1.0, 1.0, h, device=logits.device, dtype=p.dtype)
    return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], 1)


def _wider(conv: nn.Conv2d, in_channels: int) -> nn.Conv2d:
    """A convolution like `conv` that reads `in_channels` channels."""
    k, stride, pad = conv.kernel_size, conv.stride, conv.padding
    return nn.Conv2d(in_channels, conv.out_channels, k, stride, pad, bias=conv.bias is not None)


class OlderImageEncoder(ImageEncoder):
    """An image encoder with the options pretrain no longer offers (they bought nothing;
    docs/representation.md, P1 and K1): with `ray_inputs` every masked pixel also carries its
    world ray (`pixel_rays`, six more input channels); `keypoints` > 0 adds that many
    spatial-softmax keypoints per view, read by a 1x1 convolution off the CNN's stride-4 map,
    beside the features."""

    def __init__(self, ray_inputs: bool = False, keypoints: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.ray_inputs = ray_inputs
        if ray_inputs:
            if isinstance(self.cnn, ResNet18):
                self.cnn.conv1 = _wider(self.cnn.conv1, 9)
            else:
                self.cnn.net[0] = _wider(self.cnn.net[0], 9)
        self.kp = nn.Conv2d(self.cnn.early_channels, keypoints, 1) if keypoints else None
        if keypoints:
            feat, hidden = self.g[0].in_features, self.g[0].out_features
            self.g = mlp([feat + 2 * keypoints, hidden, hidden])

    def cnn_input(self, images: Tensor, masks: Tensor, cameras: Tensor) -> Tensor:
        """The masked views, with ray inputs each masked pixel's ray beside its colour."""
        x = super().cnn_input(images, masks, cameras)
        if not self.ray_inputs:
            return x
        b, v, mm, h, w = masks.shape
        rays = pixel_rays(cameras, self.res)[:, :, None] * masks[:, :, :, None]
        return torch.cat([x, rays.reshape(b * v * mm, 6, h, w)], 1)

    def features(self, x: Tensor) -> Tensor:
        """The CNN's features, with keypoints the stride-4 map's keypoints beside them."""
        if self.kp is None:
            return super().features(x)
        early, fmap = self.cnn.stages(x)
        feats = fmap.mean((2, 3)) if self.pool == "mean" else fmap.flatten(1)
        return torch.cat([feats, spatial_softargmax(self.kp(early).float())], 1)


def stored_encoder(name: str, kwargs: dict[str, Any]) -> nn.Module:
    """The encoder an artifact's stored constructor arguments describe, any version."""
    kw = dict(kwargs)
    if name != "image":
        return build_encoder(name, kw)
    kw.setdefault("norm", "group")  # version 1 stored no norm: it used GroupNorm
    older = {k: kw.pop(k) for k in ("ray_inputs", "keypoints") if k in kw}
    if any(older.values()):
        return OlderImageEncoder(**older, **kw)
    return build_encoder(name, kw)
