"""The pretrain fields that shape a decoder: which objective and its NeRF field (`mlp`,
`triplane`, `posed` read them), and the rays its loss renders (`sampling`, `nerf`).

No torch here: the CLI builds its flags from these fields when it starts.
"""

from __future__ import annotations

from dataclasses import dataclass

from nerfrl.errors import check_fields
from nerfrl.names import BALANCES, CONDITIONS, FIELDS


@dataclass(frozen=True)
class DecoderConfig:
    """Which decoder (objective), and for a NeRF its latent-conditioned field."""

    decoder: str = "comp-nerf"  # comp-nerf global-nerf comp-conv global-conv curl multi-curl
    field: str = "mlp"  # NeRF field: mlp (the paper's) | triplane (z -> three feature planes)
    plane_res: int = 32  # triplane: each plane's side in cells (a power of two)
    plane_channels: int = 16  # triplane: feature channels per plane
    pose: bool = False  # each object's latent places its field: points read in a rigid frame of z
    width: int = 256  # NeRF MLP width (triplane: its point MLP's)
    depth: int = 8  # NeRF MLP layers (mlp field)
    freqs: int = 6  # positional-encoding frequencies (0: x itself, the authors' field)
    embed: int = 0  # NeRF: x -> Linear(embed) + ReLU before it meets z (0: none; authors: 64)
    condition: str = "input"  # z in the NeRF MLP: input (first layer) | every (layer)
    sigma_bias: float = -3.0  # NeRF density output bias at initialisation
    rgb_bias: float = -3.0  # NeRF colour output bias at initialisation (sigmoid: 0.05)

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("width", "depth", "plane_channels"),
            nonnegative=("freqs", "embed"),
            choices={
                "field": FIELDS,
                "plane_res": (8, 16, 32, 64, 128),
                "condition": CONDITIONS,
            },
        )


@dataclass(frozen=True)
class SamplingConfig:
    """The rays a NeRF decoder's loss renders, and the silhouette term beside its colour loss."""

    rays: int = 1024  # rays per scene per step
    samples: int = 100  # stratified samples per ray inside the workspace box
    fg_fraction: float = 1.0  # share of rays from the dilated union mask (paper: only those)
    dilate: int = 2  # mask dilation radius in pixels
    balance: str = "pixels"  # region rays: pixels (by area) | objects (each object's mask and
    # the region one equal share each)
    mask_weight: float = 0.0  # weight of the per-object silhouette loss (paper: none)

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("rays", "samples"),
            nonnegative=("dilate", "mask_weight"),
            fraction=("fg_fraction",),
            choices={"balance": BALANCES},
        )


@dataclass(frozen=True)
class NerfConfig(SamplingConfig, DecoderConfig):
    """What a NeRF decoder reads: its field and its rays."""

    def __post_init__(self) -> None:
        DecoderConfig.__post_init__(self)
        SamplingConfig.__post_init__(self)
