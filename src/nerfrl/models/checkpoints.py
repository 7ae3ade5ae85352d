"""Reading a pretrain artifact back: its checkpoint index and the model of one checkpoint
(older formats through `models.legacy`)."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from nerfrl.errors import ConfigError
from nerfrl.models import legacy
from nerfrl.models.build import AutoEncoder, build_model
from nerfrl.models.data import DataSpec


def checkpoint_epoch(pretrain_dir: Path, which: str) -> int:
    """The epoch of checkpoint `which` ('best', 'last' or a kept epoch) of a pretrain artifact."""
    index = json.loads((pretrain_dir / "checkpoints" / "index.json").read_text())
    if which in ("best", "last"):
        return int(index[which])
    if which.isdigit() and int(which) in index["epochs"]:
        return int(which)
    raise ConfigError(f"checkpoint {which!r} not found; valid: best, last, {index['epochs']}")


def load_checkpoint(pretrain_dir: Path, which: str = "best") -> tuple[AutoEncoder, dict, int]:
    """Rebuild the model of a pretrain artifact and load checkpoint `which`
    ('best', 'last' or an epoch number). -> (model in eval mode on cpu, model.json, epoch)."""
    info = json.loads((pretrain_dir / "model.json").read_text())
    epoch = checkpoint_epoch(pretrain_dir, which)
    spec = DataSpec(
        **{
            **info["spec"],
            "objects": tuple(info["spec"]["objects"]),
            "res": tuple(info["spec"]["res"]),
        }
    )
    saved = json.loads((pretrain_dir / "config.json").read_text())
    encoder = legacy.stored_encoder(info["encoder"], info["encoder_kwargs"])
    model = build_model(legacy.model_config(saved), spec, encoder)
    legacy.adapt_decoder(model, saved)
    state = torch.load(pretrain_dir / "checkpoints" / f"epoch_{epoch:04d}.pt", map_location="cpu")
    model.load_state_dict(state["model"])
    return model.eval(), info, epoch
