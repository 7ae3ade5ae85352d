"""The project's one table of names: environments and the paper's methods (Table 1 and the
state baselines), with the colour of each in the paper's figures. Light on purpose (no torch, no
mujoco), so the CLI and experiment planning check names without importing either."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

ENV_NAMES: tuple[str, ...] = ("mug", "push", "door", "door-parts")
"""== nerfrl.envs.ENVS keys (a test holds them equal)."""
SHAPE_SPLITS: tuple[str, ...] = ("train", "test", "all")
"""Which shapes an env draws (collect, ppo, eval `shapes`): "test" only those in the env's
`in_test_region`, "train" only the others, "all" every one (as before the split existed)."""
ENV_REVISIONS: dict[str, int] = {"mug": 1}
"""Bumped when an environment's samples change (dynamics, keypoints, rendering): it enters the
id of every artifact whose config names that env (collect, ppo), hence of all built on them.
mug 1: keypoint 1 is the handle opening's centre (was the top centre)."""
LOADERS: tuple[str, ...] = ("auto", "memory", "stream")
"""How a dataset is read for training (models.data.load)."""
CONDITIONS: tuple[str, ...] = ("input", "every")
"""Where a NeRF field's latent enters its MLP (models.decoders.mlp.MlpField)."""
FIELDS: tuple[str, ...] = ("mlp", "triplane")
"""What a NeRF decoder's latent-conditioned field is (models.decoders.nerf.FIELD_CLASSES)."""
MERGES: tuple[str, ...] = ("mean", "concat")
"""How an image encoder joins its per-view features (models.encoders.image.ImageEncoder)."""
BALANCES: tuple[str, ...] = ("pixels", "objects")
"""How a NeRF decoder draws its loss-region rays (models.decoders.sampling.PixelSampler)."""
CNNS: tuple[str, ...] = ("resnet18", "convnet")
"""An image encoder's backbone: == models.encoders.image.BACKBONES keys (a test holds them
equal)."""
POOLS: tuple[str, ...] = ("mean", "flatten")
"""How an image encoder turns its CNN's map into a feature (models.encoders.image.ImageEncoder)."""
NORMS: tuple[str, ...] = ("batch", "group", "none")
"""An image encoder CNN's normalisation (models.build.validate checks it)."""
MASK_PERTURBATIONS: tuple[str, ...] = ("none", "low", "high")
"""The eval stage's mask perturbation levels: == nerfrl.rl.evaluate.PERTURBATIONS keys (a test
holds them equal)."""

UNTRAINED = ", untrained"
"""Method-name suffix of an encoder frozen before its first step (pretrain epochs 0)."""
STANDARDISED = " (standardised)"
"""Method-name suffix of PPO runs on latents standardised by the dataset statistics (ppo
normalize), so those runs never pool with the others; always the last suffix."""


PPO_DEFAULTS: dict[str, float] = {
    "n_envs": 2,
    "n_steps": 2048,
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "ent_coef": 0.0,
    "gamma": 0.99,
    "gae_lambda": 0.95,
}
"""The PPO setting method names leave out: the ppo stage's defaults, SB3's own at 2 envs (a
test holds all three equal)."""


def ppo_setting(config: Mapping[str, Any]) -> str:
    """How a ppo config's setting differs from PPO_DEFAULTS (", n_steps 512, 8 envs"), so runs
    of two settings (a screen) never pool under one name; "" where it does not, and for random
    actions, which no setting changes."""
    if config.get("state") == "random":
        return ""
    parts = [
        f"{config[k]} envs" if k == "n_envs" else f"{k} {config[k]:g}"
        for k, default in PPO_DEFAULTS.items()
        if k in config and config[k] != default
    ]
    return "".join(f", {p}" for p in parts)


def variant_label(
    base: str,
    untrained: bool = False,
    width: int | None = None,
    standardised: bool = False,
    setting: str = "",
) -> str:
    """A method's name as figures and tables give it: `base` (the paper's name), then
    UNTRAINED, ", width N" for a convnet of another width than 32 (see other_width), the PPO
    `setting` (ppo_setting) and STANDARDISED, in that order, each where it applies."""
    return (
        base
        + (UNTRAINED if untrained else "")
        + (f", width {width}" if width else "")
        + setting
        + (STANDARDISED if standardised else "")
    )


@dataclass(frozen=True)
class Method:
    """A representation PPO can learn on: a learned encoder (encoder + decoder of pretrain) or a
    state kind of the ppo stage."""

    label: str  # the paper's name, used in figures and tables
    colour: tuple[int, int, int]  # RGB of the paper's legends (Pose, Random: ours)
    encoder: str | None = None
    decoder: str | None = None
    state: str | None = None
    untrained: bool = False  # the encoder frozen before its first step (pretrain epochs 0)


METHODS: dict[str, Method] = {
    "comp+field": Method("NeRF-RL comp.+field", (255, 43, 10), "field", "comp-nerf"),
    "comp+image": Method("NeRF-RL comp.+image", (36, 168, 87), "image", "comp-nerf"),
    "global+image": Method("NeRF-RL global+image", (8, 75, 131), "image", "global-nerf"),
    "conv-c": Method("Conv. Autoencoder, c", (14, 149, 148), "image", "comp-conv"),
    "conv-g": Method("Conv. Autoencoder, g", (176, 176, 176), "image", "global-conv"),
    "curl": Method("CURL", (114, 61, 70), "image", "curl"),
    "multi-curl": Method("Multi-CURL", (96, 153, 45), "field", "multi-curl"),
    "untrained": Method(
        variant_label("NeRF-RL comp.+image", untrained=True),
        (189, 158, 57),
        "image",
        "comp-nerf",
        untrained=True,
    ),
    "keypoints": Method("Keypoints", (243, 167, 18), state="keypoints"),
    "pose": Method("Pose", (148, 103, 189), state="pose"),
    "random": Method("Random", (0, 0, 0), state="random"),
}
"""Experiment-file name -> method."""

STATES: tuple[str, ...] = tuple(m.state for m in METHODS.values() if m.state)
RENDERABLE: tuple[str, ...] = ("comp-nerf", "global-nerf")
"""Decoders with a density field that `render` draws: == the DECODERS whose class has_field
(a test holds them equal), here so that planning imports no torch."""
RECONSTRUCTING: tuple[str, ...] = ("comp-nerf", "global-nerf", "comp-conv", "global-conv")
"""Decoders that draw whole images, which the representation report scores: == the DECODERS
whose class reconstructs (a test holds them equal)."""


def method_label(encoder: str, decoder: str) -> str:
    """The paper's name of an encoder/decoder pair (else 'decoder+encoder')."""
    for m in METHODS.values():
        if (m.encoder, m.decoder) == (encoder, decoder):
            return m.label
    return f"{decoder}+{encoder}"


def other_width(config: Mapping[str, Any]) -> int | None:
    """A pretrain config's convnet width where it is not 32 (the first tables' width, which
    method names leave out), else None; a field encoder has no convnet."""
    width = int(config.get("cnn_width", 32))
    image = config.get("encoder", "image") == "image" and config.get("cnn") == "convnet"
    return width if image and width != 32 else None


def state_label(state: str) -> str:
    """The paper's name of a state kind ("keypoints" -> "Keypoints")."""
    return next(m.label for m in METHODS.values() if m.state == state)
