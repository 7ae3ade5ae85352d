"""The pretrain fields in groups, each beside the component it configures: the model
(`encoders.config`, `decoders.config`), the optimisation (`train`, `schedule`) and the report
(`report`). The pretrain stage's Config is their union, so flags and experiment-file keys stay
one flat set of names.

No torch here: the CLI builds its flags from these fields when it starts.
"""

from __future__ import annotations

from dataclasses import dataclass

from nerfrl.errors import check_fields
from nerfrl.models.decoders.config import NerfConfig
from nerfrl.models.encoders.config import EncoderConfig


@dataclass(frozen=True)
class ModelConfig(NerfConfig, EncoderConfig):
    """What `models.build.build_model` reads: the encoder and the decoder that trains it."""

    def __post_init__(self) -> None:
        from nerfrl.models.build import validate

        EncoderConfig.__post_init__(self)
        NerfConfig.__post_init__(self)
        validate(self.encoder, self.decoder, self.norm)


@dataclass(frozen=True)
class OptimConfig:
    """The training loop's budget, learning-rate schedule, weight average and kept epochs."""

    epochs: int = 100  # passes over the training split (0: keep the untrained encoder)
    batch: int = 3  # scenes per step (paper: 3, one random view each for NeRF decoders)
    lr: float = 1e-4  # Adam learning rate
    warmup: int = 0  # steps of linear learning-rate warm-up
    lr_final: float = 1.0  # learning rate at the end as a fraction of lr (exponential decay)
    ema: float = 0.0  # decay of the weight average that reports and checkpoints use (0: none)
    steps: int = 0  # stop after this many optimiser steps (0: all epochs); the lr decay ends there
    checkpoints: tuple[int, ...] = (10, 30, 100)  # kept epochs (those <= epochs) and the last
    seed: int = 0  # initialisation, batches, rays and the train/val split
    amp: bool = True  # bf16/fp16 autocast (CUDA only)

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("batch", "lr", "lr_final", "checkpoints"),
            nonnegative=("epochs", "warmup", "steps", "seed"),
            fraction=("ema",),
        )


@dataclass(frozen=True)
class ReportConfig:
    """The held-out episodes and what the representation report measures on them."""

    val_fraction: float = 0.1  # episodes held out for validation
    val_samples: int = 48  # held-out samples of the report, one per held-out episode if it can
    report_every: int = 0  # steps between representation reports (0: kept epochs only)
    report_geometry: int = 0  # held-out samples each report meshes against the true geometry

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("val_samples",),
            nonnegative=("report_every", "report_geometry"),
            fraction=("val_fraction",),
        )


@dataclass(frozen=True)
class TrainConfig(ReportConfig, OptimConfig, ModelConfig):
    """What `models.train.train` reads: the model, its optimisation and its report, and where
    and how long it may run (runtime choices, not part of the artifact id)."""

    max_minutes: float = 0.0  # guard: fail, keeping no artifact, past this many training minutes
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)

    def __post_init__(self) -> None:
        ModelConfig.__post_init__(self)
        OptimConfig.__post_init__(self)
        ReportConfig.__post_init__(self)
        check_fields(self, nonnegative=("max_minutes",))
