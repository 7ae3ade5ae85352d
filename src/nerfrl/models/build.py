"""Building an encoder and the decoder that trains it from a pretrain config (`ModelConfig`)."""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from nerfrl.errors import ConfigError
from nerfrl.models.config import ModelConfig
from nerfrl.models.data import Batch, DataSpec
from nerfrl.models.decoders import DECODERS
from nerfrl.models.decoders.base import Decoder
from nerfrl.models.decoders.contrastive import ContrastiveDecoder
from nerfrl.models.decoders.conv import ConvDecoder
from nerfrl.models.decoders.nerf import NerfDecoder
from nerfrl.models.encoders.field import FieldEncoder
from nerfrl.models.encoders.image import ImageEncoder
from nerfrl.names import NORMS

ENCODERS: dict[str, type[nn.Module]] = {
    "image": ImageEncoder,  # a CNN per masked view + camera, merged over views
    "field": FieldEncoder,  # pixel-aligned features on a 3D grid, 3D CNN
}


def validate(encoder: str, decoder: str, norm: str = "batch") -> None:
    """One clear line naming the valid choices for an unknown or senseless combination."""
    if norm not in NORMS:
        raise ConfigError(f"unknown norm {norm!r}; valid: {', '.join(NORMS)}")
    if decoder not in DECODERS:
        raise ConfigError(f"unknown decoder {decoder!r}; valid decoders: {', '.join(DECODERS)}")
    if encoder not in ENCODERS:
        raise ConfigError(f"unknown encoder {encoder!r}; valid encoders: {', '.join(ENCODERS)}")
    ok = DECODERS[decoder].encoders
    if encoder not in ok:
        msg = f"decoder {decoder!r} cannot train encoder {encoder!r}; valid: {', '.join(ok)}"
        raise ConfigError(msg)


def field_box(spec: DataSpec, cube: float) -> list[list[float]]:
    """The field encoder's grid box: a cube of side `cube` metres centred on the workspace
    (the paper's 0.5 m), or the workspace box itself when cube <= 0."""
    lo, hi = spec.workspace
    if cube <= 0:
        return [list(lo), list(hi)]
    c = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
    return [[x - cube / 2 for x in c], [x + cube / 2 for x in c]]


def encoder_kwargs(cfg: ModelConfig, spec: DataSpec) -> dict[str, Any]:
    """JSON constructor arguments of the encoder (stored with checkpoints and frozen encoders)."""
    validate(cfg.encoder, cfg.decoder, cfg.norm)
    d = DECODERS[cfg.decoder]
    kw: dict[str, Any] = {
        "objects": len(spec.objects),
        "res": list(spec.res),
        "latent": cfg.latent,
        "compositional": d.compositional,
    }
    if d.pairs == "crop":
        if not 0 <= cfg.curl_view < spec.views:
            raise ConfigError(f"curl_view {cfg.curl_view} out of range; valid: 0..{spec.views - 1}")
        kw |= {"views": [cfg.curl_view], "use_masks": False}
    if cfg.encoder == "image":
        kw |= {
            "enc_res": cfg.enc_res,
            "norm": cfg.norm,
            "cnn": cfg.cnn,
            "pool": cfg.pool,
            "hidden": cfg.hidden,
        }
        if cfg.cnn == "convnet":
            kw["cnn_width"] = cfg.cnn_width
        if cfg.merge != "mean":  # a mean encoder has no view count: its arguments name neither
            kw |= {"merge": cfg.merge, "n_views": len(kw.get("views", range(spec.views)))}
    else:
        kw |= {
            "workspace": field_box(spec, cfg.field_cube),
            "grid": cfg.grid,
            "features": cfg.field_features,
        }
    return kw


def build_encoder(name: str, kwargs: dict[str, Any]) -> nn.Module:
    """ENCODERS[name](**kwargs), with the error line of `validate` for unknown names."""
    if name not in ENCODERS:
        raise ValueError(f"unknown encoder {name!r}; valid encoders: {', '.join(ENCODERS)}")
    return ENCODERS[name](**kwargs)


class AutoEncoder(nn.Module):
    """An encoder and the decoder/objective that trains it."""

    def __init__(self, encoder: nn.Module, decoder: Decoder) -> None:
        super().__init__()
        self.encoder, self.decoder = encoder, decoder

    def loss(self, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """The decoder's training loss and its scalar metrics."""
        return self.decoder.loss(self.encoder, batch)


def build_model(cfg: ModelConfig, spec: DataSpec, encoder: nn.Module | None = None) -> AutoEncoder:
    """Encoder + decoder for a pretrain config on data of `spec`; `encoder`: one built from an
    artifact's stored arguments (`models.legacy.stored_encoder`) in place of the one `cfg`
    describes."""
    if encoder is None:
        encoder = build_encoder(cfg.encoder, encoder_kwargs(cfg, spec))
    d = DECODERS[cfg.decoder]
    k = encoder.k
    if d.kind == "nerf":
        ws = [list(spec.workspace[0]), list(spec.workspace[1])]
        decoder: Decoder = NerfDecoder(k, spec.res, ws, cfg)
    elif d.kind == "conv":
        decoder = ConvDecoder(k, spec.res)
    else:
        decoder = ContrastiveDecoder(encoder, encoder.m_lat * k, d.pairs)
    return AutoEncoder(encoder, decoder)
