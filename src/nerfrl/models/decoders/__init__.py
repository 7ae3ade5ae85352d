"""Decoders / objectives that supervise an encoder; each row names the encoders it can train.

The registry and `config` (the pretrain fields that shape a decoder) import no torch, so the CLI
checks names and builds configs without it; a spec's `cls` imports its class.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from nerfrl.models.decoders.base import Decoder


@dataclass(frozen=True)
class DecoderSpec:
    """kind: nerf | conv | contrastive; compositional: one latent per object (else one global
    latent from the union mask); encoders: the encoder names this objective can train."""

    kind: str
    compositional: bool
    encoders: tuple[str, ...]
    pairs: str = ""

    @property
    def cls(self) -> type[Decoder]:
        """The decoder class of this kind (its capability flags answer without building it)."""
        return decoder_classes()[self.kind]


def decoder_classes() -> dict[str, type[Decoder]]:
    """Each kind's decoder class (imports torch)."""
    from nerfrl.models.decoders.contrastive import ContrastiveDecoder
    from nerfrl.models.decoders.conv import ConvDecoder
    from nerfrl.models.decoders.nerf import NerfDecoder

    return {"nerf": NerfDecoder, "conv": ConvDecoder, "contrastive": ContrastiveDecoder}


DECODERS: dict[str, DecoderSpec] = {
    "comp-nerf": DecoderSpec("nerf", True, ("image", "field")),  # NeRF-RL compositional
    "global-nerf": DecoderSpec("nerf", False, ("image", "field")),  # NeRF-RL global
    "comp-conv": DecoderSpec("conv", True, ("image", "field")),  # Conv. Autoencoder, c
    "global-conv": DecoderSpec("conv", False, ("image", "field")),  # Conv. Autoencoder, g
    "curl": DecoderSpec("contrastive", False, ("image",), pairs="crop"),  # CURL, one view
    "multi-curl": DecoderSpec("contrastive", True, ("image", "field"), pairs="views"),  # TCN pairs
}

__all__ = ["DECODERS", "DecoderSpec", "decoder_classes"]
