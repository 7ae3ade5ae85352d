"""The pretrain fields that shape an encoder (`models.build.encoder_kwargs` reads them).

No torch here: the CLI builds its flags from these fields when it starts.
"""

from __future__ import annotations

from dataclasses import dataclass

from nerfrl.errors import check_fields
from nerfrl.names import CNNS, MERGES, POOLS


@dataclass(frozen=True)
class EncoderConfig:
    """Which encoder, and its shape; the defaults are the paper's (Sec. 4, App. B)."""

    encoder: str = "image"  # image (a CNN per masked view) | field (a 3D grid of pixel features)
    latent: int = 64  # k per object (global: 64 * m)
    grid: int = 40  # field encoder grid points per axis
    field_features: int = 32  # field encoder: 2D feature channels sampled at each grid point
    field_cube: float = 0.5  # side (m) of the grid's cube at the workspace centre; 0: workspace
    enc_res: int = 32  # ResNet-18 input resolution of the image encoder
    norm: str = "batch"  # image encoder CNN normalisation: batch | group | none
    cnn: str = "resnet18"  # image encoder backbone: resnet18 | convnet
    cnn_width: int = 32  # convnet: first layer's channels (then 2x, 4x, 4x); cost ~ its square
    pool: str = "mean"  # image encoder CNN map -> feature: mean (global pooling) | flatten
    hidden: int = 256  # image encoder per-view feature width (the authors': 128)
    merge: str = "mean"  # image encoder: views -> object by mean (the paper's) | concat (by view)
    curl_view: int = 0  # the single view CURL encodes

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("latent", "grid", "field_features", "hidden"),
            nonnegative=("field_cube", "enc_res", "curl_view"),
            choices={
                "cnn": CNNS,
                "cnn_width": (8, 16, 32, 64),
                "pool": POOLS,
                "merge": MERGES,
            },
        )
