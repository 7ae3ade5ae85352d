"""What a trained policy sees, in one place for the stage that trains it and those that test it:
the environment's constructor keywords, the feature map (frozen latents or a state vector) and
`ppo.json`, the typed record a ppo artifact keeps of both."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nerfrl.names import method_label as label_of
from nerfrl.names import state_label
from nerfrl.rl.wrapper import EncoderFeatures, Featurizer, MaskTransform, StateFeatures

if TYPE_CHECKING:
    from nerfrl.models.records import EncoderInfo


def env_kwargs(
    views: int, res: Any, single_shape: bool, state: str | None, shapes: str = "all"
) -> dict[str, Any]:
    """Constructor keywords of the environment; pose implies the single-shape variant. `shapes`
    appears only where it is a split, so the env_kwargs of an `all` policy read as before."""
    kwargs = {"views": views, "res": res, "single_shape": single_shape or state == "pose"}
    return kwargs if shapes == "all" else {**kwargs, "shapes": shapes}


def make_featurizer(
    env: str,
    state: str | None,
    kwargs: dict[str, Any],
    encoder_dir: Path | None,
    device: str,
    normalize: bool = False,
    mask_transform: MaskTransform | None = None,
) -> Featurizer:
    """The policy input: a frozen encoder's latents (standardised by its dataset statistics if
    `normalize`), or the state baseline's vector."""
    if encoder_dir is None:
        import nerfrl.envs

        made = nerfrl.envs.make(env, **kwargs)
        space = made.observation_space
        made.close()
        key = "keypoints" if state == "keypoints" else "state"
        return StateFeatures(key, int(np.prod(space[key].shape)))
    from nerfrl.models.frozen import FrozenEncoder

    enc = FrozenEncoder.load(encoder_dir, device=device)
    mean = std = None
    if normalize:
        stats = np.load(encoder_dir / "latent_stats.npz")
        mean, std = stats["mean"].astype(np.float32), stats["std"].astype(np.float32)
    return EncoderFeatures(enc, mean, std, mask_transform)


def method_label(state: str | None, meta: EncoderInfo | None) -> str:
    """The paper's name of a representation: the state kind's, or the frozen encoder's."""
    if state is not None:
        return state_label(state)
    if meta is None:
        raise ValueError("an encoder run needs the frozen encoder's encoder.json")
    return meta.method or label_of(meta.encoder, meta.decoder)


@dataclass(frozen=True)
class PolicyInfo:
    """ppo.json: the run's config, the method's label, the encoder's names and input spec (None
    for state runs), the feature size and the env's constructor keywords."""

    config: dict[str, Any]
    method: str
    encoder: dict[str, Any] | None
    dim: int
    env_kwargs: dict[str, Any]

    FILE = "ppo.json"

    @property
    def env(self) -> str:
        return str(self.config["env"])

    @property
    def state(self) -> str | None:
        return self.config.get("state")

    @property
    def normalize(self) -> bool:
        return bool(self.config.get("normalize", False))

    def write(self, directory: Path) -> None:
        (directory / self.FILE).write_text(json.dumps(asdict(self), indent=1))

    @classmethod
    def read(cls, directory: Path) -> PolicyInfo:
        raw = json.loads((directory / cls.FILE).read_text())
        return cls(
            raw["config"], raw["method"], raw.get("encoder"), int(raw["dim"]), raw["env_kwargs"]
        )
