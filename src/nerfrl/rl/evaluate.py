"""Test rollouts on fixed seeds, success-rate confidence intervals, mask perturbations and GIFs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from nerfrl.rl.stats import wilson_interval

PERTURBATIONS: dict[str, int] = {"none": 0, "low": 2, "high": 6}
"""Patches removed per object per view (paper appendix, "Mask Perturbations")."""

Act = Callable[[np.ndarray], np.ndarray]
FrameHook = Callable[[int, np.ndarray], None]


@dataclass(frozen=True)
class Episode:
    """One test rollout; a success if any step reported success (see `is_success`)."""

    seed: int
    success: bool
    ret: float
    length: int


def is_success(info: dict) -> bool:
    """The contract's info["is_success"]; info["success"] is accepted as its alias."""
    return bool(info.get("is_success", info.get("success", False)))


def run_episodes(
    venv: VecEnv, act: Act, first_seed: int, episodes: int, on_step: FrameHook | None = None
) -> list[Episode]:
    """Episode i runs from env seed first_seed + i, whatever num_envs is, so results do not
    depend on how episodes are spread over workers.

    Episodes run in waves of num_envs (VecEnv.seed gives env j the seed s + j at the next reset);
    envs whose episode has ended keep stepping until the wave ends and are ignored.
    on_step(episode index, active env indices) is called before every step (for videos).
    """
    n = venv.num_envs
    out: list[Episode] = []
    for start in range(0, episodes, n):
        venv.seed(first_seed + start)
        obs = venv.reset()
        active = np.arange(n) < min(n, episodes - start)
        ret = np.zeros(n)
        length = np.zeros(n, dtype=np.int64)
        success = np.zeros(n, dtype=bool)
        while active.any():
            if on_step is not None:
                on_step(start, np.flatnonzero(active))
            obs, rewards, dones, infos = venv.step(act(obs))
            ret[active] += rewards[active]
            length[active] += 1
            for i in np.flatnonzero(active):
                success[i] |= is_success(infos[i])
                if dones[i]:
                    active[i] = False
                    ep = Episode(
                        first_seed + start + int(i), bool(success[i]), float(ret[i]), int(length[i])
                    )
                    out.append(ep)
    return sorted(out, key=lambda e: e.seed)


def random_actor(venv: VecEnv, seed: int) -> Act:
    """Uniform random actions from the action space, seeded (the "random" reference curve)."""
    space = venv.action_space
    space.seed(seed)
    return lambda obs: np.stack([space.sample() for _ in range(len(obs))])


@dataclass(frozen=True)
class Summary:
    """Success rate with a 95% Wilson interval and mean return over a set of episodes."""

    episodes: int
    success_rate: float
    ci_low: float
    ci_high: float
    mean_return: float

    @staticmethod
    def of(eps: Sequence[Episode]) -> Summary:
        k = sum(e.success for e in eps)
        lo, hi = wilson_interval(k, len(eps))
        mean_ret = float(np.mean([e.ret for e in eps]))
        return Summary(len(eps), k / len(eps), lo, hi, mean_ret)


def remove_patches(
    masks: np.ndarray, n_patches: int, size: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Clear n_patches square patches of side `size` from every object's mask in every view.

    Each patch is centred on a random pixel of that object's mask (uniform over the image when the
    mask is empty), so the perturbation hits the object rather than the background.
    masks: bool [N,V,m,H,W] -> (perturbed copy [N,V,m,H,W], boxes int [N,V,m,n_patches,4] as
    (row0, col0, row1, col1), half-open, clipped to the image).
    """
    out = np.array(masks, dtype=bool, copy=True)
    n, v, m, h, w = out.shape
    boxes = np.zeros((n, v, m, n_patches, 4), dtype=np.int64)
    for idx in np.ndindex(n, v, m):
        rows, cols = np.nonzero(masks[idx])
        for p in range(n_patches):
            if rows.size:
                j = rng.integers(rows.size)
                r, c = int(rows[j]), int(cols[j])
            else:
                r, c = int(rng.integers(h)), int(rng.integers(w))
            r0, c0 = max(0, r - size // 2), max(0, c - size // 2)
            r1, c1 = min(h, r0 + size), min(w, c0 + size)
            out[idx][r0:r1, c0:c1] = False
            boxes[idx + (p,)] = (r0, c0, r1, c1)
    return out, boxes


@dataclass
class MaskPerturbation:
    """Mask transform for `EncoderFeatures`: a seeded stream of patch removals.

    The paper does not state the patch size; we use a side of `patch_frac` of the image height.
    """

    n_patches: int
    patch_frac: float = 0.125
    seed: int = 0
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        size = max(1, round(self.patch_frac * masks.shape[-2]))
        return remove_patches(masks, self.n_patches, size, self.rng)[0]


def views_frame(images: np.ndarray, *extra: np.ndarray | None) -> np.ndarray:
    """Views side by side, above one more row per extra image set (e.g. the masked views the
    encoder saw, reconstructions); None entries are skipped.

    images, each extra: uint8 [V,H,W,3] -> uint8 [H * rows, V*W, 3].
    """
    rows = [np.concatenate(list(x), axis=1) for x in (images, *extra) if x is not None]
    return np.concatenate(rows, axis=0)


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: int = 10) -> Path:
    """uint8 [H,W,3] frames -> an endlessly looping GIF."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=1000 // fps, loop=0)
    return path


Frames = dict[int, list[np.ndarray]]
Reconstruct = Callable[[np.ndarray, np.ndarray], np.ndarray]


def test_rollouts(
    venv: VecEnv,
    policy: Path | None,
    first_seed: int,
    episodes: int,
    video: int = 0,
    show_masks: bool = False,
    seed: int = 0,
    recon: Reconstruct | None = None,
) -> tuple[list[Episode], Frames]:
    """Episodes of a saved SB3 policy (None: uniform random actions seeded by `seed`) on the
    env seeds first_seed, first_seed + 1, ..., and GIF frames of the first `video` of them: the
    views; with `show_masks` also the views cut to the masks the encoder received; given
    `recon`, the reconstruction from the latent the policy acted on."""
    if policy is None:
        act = random_actor(venv, seed)
    else:
        from stable_baselines3 import PPO

        model = PPO.load(policy, device="cpu")

        def act(obs: np.ndarray) -> np.ndarray:
            return model.predict(obs, deterministic=True)[0]

    frames: Frames = {i: [] for i in range(video)}

    def record(start: int, active: np.ndarray) -> None:
        featurizer = getattr(venv, "featurizer", None)
        masks = getattr(featurizer, "last_masks", None)
        latents = getattr(featurizer, "last_latents", None)
        raw = venv.last_raw
        for i in active:
            if start + i < video:
                img = raw["images"][i]
                v = len(img) if masks is None else masks.shape[1]
                img = img[:v]
                seen = rendered = None
                if show_masks and masks is not None:
                    seen = img * masks[i].any(axis=1)[..., None].astype(np.uint8)
                if recon is not None and latents is not None:
                    rendered = recon(latents[i], raw["cameras"][i][:v])
                frames[start + i].append(views_frame(img, seen, rendered))

    eps = run_episodes(venv, act, first_seed, episodes, record if video else None)
    return eps, frames
