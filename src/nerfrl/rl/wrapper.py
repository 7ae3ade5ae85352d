"""The policy input: raw dict observations from the environments, turned into flat feature vectors.

Environments return raw observations (views, masks, cameras, keypoints, state). `EncodingVecEnv`
sits between the vectorised environments and PPO and turns the whole batch into features in one
call: a frozen encoder's latents, or a state baseline's vector. PPO therefore trains a plain
`MlpPolicy`, its rollout buffer stores latents (not images), and it never sees the encoder.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

Obs = dict[str, np.ndarray]
MaskTransform = Callable[[np.ndarray], np.ndarray]


class Encoder(Protocol):
    """What `nerfrl.models.frozen.FrozenEncoder` offers to RL."""

    dim: int
    spec: dict[str, Any]
    threads: int | None
    device: Any

    def encode(self, images: np.ndarray, masks: np.ndarray, cameras: np.ndarray) -> np.ndarray:
        """uint8 [N,V,H,W,3], bool [N,V,m,H,W], float32 [N,V,3,4] -> float32 [N, dim]."""
        ...


class Featurizer(Protocol):
    """Maps a batch of raw observations to policy inputs; `keys` are the entries it reads, so the
    environment workers send only those through their pipes."""

    dim: int
    keys: tuple[str, ...]

    @property
    def in_workers(self) -> bool:
        """Whether each environment worker should compute its own features (`FeaturizedEnv`)."""
        ...

    def on_one_thread(self) -> Featurizer:
        """This featurizer computing on one thread (in a worker, beside the others)."""
        ...

    def __call__(self, obs: Obs) -> np.ndarray:
        """Batched raw observation (each entry [N, ...]) -> float32 [N, dim]."""
        ...


@dataclass
class StateFeatures:
    """A privileged baseline: flattened expert keypoints ("keypoints") or pose ("state")."""

    key: str
    dim: int

    @property
    def keys(self) -> tuple[str, ...]:
        return (self.key,)

    @property
    def in_workers(self) -> bool:
        return False  # a copy of a few numbers: cheaper than anything a worker could save

    def on_one_thread(self) -> StateFeatures:
        return self

    def __call__(self, obs: Obs) -> np.ndarray:
        x = np.asarray(obs[self.key], dtype=np.float32)
        return x.reshape(x.shape[0], -1)


@dataclass
class EncoderFeatures:
    """Latents of a frozen encoder, optionally standardised with the dataset's latent statistics.

    `mask_transform` (evaluation only) alters the masks before encoding, never the images.
    """

    encoder: Encoder
    mean: np.ndarray | None = None
    std: np.ndarray | None = None
    mask_transform: MaskTransform | None = None
    keys: tuple[str, ...] = field(default=("images", "masks", "cameras"))
    last_masks: np.ndarray | None = field(default=None, init=False, repr=False)
    last_latents: np.ndarray | None = field(default=None, init=False, repr=False)

    @property
    def dim(self) -> int:
        return int(self.encoder.dim)

    @property
    def in_workers(self) -> bool:
        """On CPU, yes: n_envs single-observation forwards side by side in the workers, each on
        one thread, beat one batched forward in the main process while the workers wait, and
        the pipes carry latents instead of images. Not with a mask transform (evaluation keeps
        the masks it showed the encoder) nor on CUDA (one batched forward on the GPU)."""
        return self.mask_transform is None and str(self.encoder.device) == "cpu"

    def on_one_thread(self) -> EncoderFeatures:
        self.encoder.threads = 1
        return self

    def __call__(self, obs: Obs) -> np.ndarray:
        masks = obs["masks"]
        if self.mask_transform is not None:
            masks = self.mask_transform(masks)
        self.last_masks = masks  # what the encoder saw, for videos
        z = np.asarray(self.encoder.encode(obs["images"], masks, obs["cameras"]), np.float32)
        self.last_latents = z  # before standardisation, for reconstructions in videos
        if self.mean is not None and self.std is not None:
            z = (z - self.mean) / np.maximum(self.std, 1e-6)
        return z.astype(np.float32, copy=False)


class FeaturizedEnv(gym.ObservationWrapper):
    """One environment whose observations are already its features: run in an environment
    worker, it renders and encodes there, on the worker's own core."""

    def __init__(self, env: gym.Env, featurizer: Featurizer) -> None:
        super().__init__(env)
        self.featurizer = featurizer
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (featurizer.dim,), np.float32)

    def observation(self, observation: Obs) -> np.ndarray:
        batch = {k: np.asarray(observation[k])[None] for k in self.featurizer.keys}
        return self.featurizer(batch)[0]


def _stack(obs_list: list[Obs]) -> Obs:
    return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}


class EncodingVecEnv(VecEnvWrapper):
    """Vectorised environments whose observations are features of the raw dict observations.

    All environments of a step (plus any terminal observations SB3 keeps for bootstrapping on
    truncation) are featurised in a single batched call. `last_raw` holds the latest raw batch
    (the featurizer's keys plus `keep`, e.g. images for videos of state policies).
    """

    def __init__(self, venv: VecEnv, featurizer: Featurizer, keep: tuple[str, ...] = ()) -> None:
        space = gym.spaces.Box(-np.inf, np.inf, (featurizer.dim,), np.float32)
        super().__init__(venv, observation_space=space)
        self.featurizer = featurizer
        self.keys = tuple(dict.fromkeys(featurizer.keys + keep))
        self.last_raw: Obs = {}

    def _raw(self, obs: Any) -> Obs:
        return {k: np.asarray(obs[k]) for k in self.keys}

    def reset(self) -> np.ndarray:
        self.last_raw = self._raw(self.venv.reset())
        return self.featurizer(self.last_raw)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.last_raw = self._raw(obs)
        terminal = [i for i, info in enumerate(infos) if "terminal_observation" in info]
        if not terminal:
            return self.featurizer(self.last_raw), rewards, dones, infos
        batch = [{k: v[i] for k, v in self.last_raw.items()} for i in range(self.num_envs)]
        batch += [self._raw(infos[i]["terminal_observation"]) for i in terminal]
        features = self.featurizer(_stack(batch))
        for j, i in enumerate(terminal):
            infos[i]["terminal_observation"] = features[self.num_envs + j]
        return features[: self.num_envs], rewards, dones, infos
