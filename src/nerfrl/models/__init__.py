"""Encoder/decoder models for state-representation learning, assembled from the registries."""

from __future__ import annotations

from typing import Any, Protocol

from torch import Tensor, nn

from nerfrl.errors import ConfigError
from nerfrl.models.data import Batch, DataSpec
from nerfrl.models.decoders import DECODERS, ContrastiveDecoder, ConvDecoder, Decoder, NerfDecoder
from nerfrl.models.decoders.nerf import NerfConfig
from nerfrl.models.encoders import ENCODERS


class ModelConfig(NerfConfig, Protocol):
    """The fields of the pretrain stage's Config that shape the model (the decoder's, and the
    encoder's below); their defaults and docs live in that Config."""

    encoder: str
    decoder: str
    latent: int
    grid: int
    field_features: int
    field_cube: float
    enc_res: int
    norm: str
    cnn: str
    cnn_width: int
    pool: str
    hidden: int
    merge: str
    curl_view: int


NORMS = ("batch", "group", "none")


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


def stored_encoder_kwargs(name: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """An artifact's stored encoder arguments, completed: version-1 image encoders name no
    `norm` and used GroupNorm."""
    return {"norm": "group", **kwargs} if name == "image" else dict(kwargs)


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


def build_model(
    cfg: ModelConfig, spec: DataSpec, encoder_kw: dict[str, Any] | None = None
) -> AutoEncoder:
    """Encoder + decoder for a pretrain config on data of `spec`; `encoder_kw`: the encoder's
    stored constructor arguments in place of those `cfg` gives (an artifact's, when loading)."""
    if encoder_kw is None:
        encoder_kw = encoder_kwargs(cfg, spec)
    encoder = build_encoder(cfg.encoder, encoder_kw)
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


__all__ = [
    "AutoEncoder",
    "build_encoder",
    "build_model",
    "encoder_kwargs",
    "stored_encoder_kwargs",
    "validate",
]
