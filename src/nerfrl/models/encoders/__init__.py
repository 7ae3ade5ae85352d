"""Encoders: posed multi-view images (+ masks) -> per-object (or global) latents [B, m', k]."""

from torch import nn

from nerfrl.models.encoders.field import FieldEncoder
from nerfrl.models.encoders.image import ImageEncoder

ENCODERS: dict[str, type[nn.Module]] = {
    "image": ImageEncoder,  # ResNet-18 per masked view + camera, averaged over views
    "field": FieldEncoder,  # pixel-aligned features on a 3D grid, 3D CNN
}

__all__ = ["ENCODERS", "FieldEncoder", "ImageEncoder"]
