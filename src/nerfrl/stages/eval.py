"""Stage `eval`: test a trained policy, optionally with perturbed masks, and record GIF rollouts.

The policy is never retrained; mask perturbations (paper appendix, "Mask Perturbations") change
the masks fed to the frozen encoder, never the images. Test episodes use env seeds
2*10**6 + 10**4 seed + i, disjoint from the training-time evaluation seeds that chose the best
checkpoint. Artifact: eval.json, episodes.csv and videos/episode_*.gif (views side by side; under
mask perturbation a row shows the views cut to the perturbed masks the encoder received; for
NeRF encoders a last row shows the decoder's reconstruction from the current latent).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

VERSION = 1
INPUTS: dict[str, str] = {"policy": "ppo"}
"""The frozen encoder is found through the ppo artifact's encoder_ref.json or inputs["encoder"]."""
SUMMARY = ("checkpoint", "mask_perturb", "episodes")


@dataclass(frozen=True)
class Config:
    """Evaluation of one ppo artifact."""

    episodes: int = 30
    """Test rollouts (paper: 30)."""
    checkpoint: str = "best"
    """"best" (highest training-time eval success), "last", or a step number."""
    mask_perturb: str = "none"
    """"none", "low" (2 patches) or "high" (6 patches) per object per view."""
    patch_frac: float = 0.125
    """Patch side as a fraction of the image height: 8 px at 64 px (the paper gives no size;
    chosen so that, as in its figures, a mug keeps its outline while a small pusher can vanish)."""
    video: int = 0
    """Number of test rollouts written as GIFs (views side by side)."""
    seed: int = 0
    """Offsets the test seeds and seeds the perturbation patches."""
    n_envs: int = 2
    device: str = "auto"


PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {"episodes": 4, "video": 1},
    "paper": {"episodes": 30},
}


def select_checkpoint(ppo_dir: Path, which: str) -> tuple[int, Path]:
    """(step, path) of the requested checkpoint of a ppo artifact."""
    from nerfrl.rl.ppo import Checkpoint, best_checkpoint

    cks = [Checkpoint(**c) for c in json.loads((ppo_dir / "checkpoints.json").read_text())]
    if not cks:
        raise ValueError(f"{ppo_dir} has no checkpoints (a random-policy run?)")
    if which == "best":
        ck = best_checkpoint(cks)
    elif which == "last":
        ck = max(cks, key=lambda c: c.step)
    else:
        match = [c for c in cks if str(c.step) == which]
        if not match:
            raise ValueError(f"no checkpoint at step {which}; have {[c.step for c in cks]}")
        ck = match[0]
    return ck.step, ppo_dir / "checkpoints" / ck.path


def encoder_dir_of(ppo_dir: Path, inputs: dict[str, Path]) -> Path | None:
    if "encoder" in inputs:
        return Path(inputs["encoder"])
    ref = ppo_dir / "encoder_ref.json"
    return Path(json.loads(ref.read_text())["path"]) if ref.is_file() else None


def reconstructor(encoder_dir: Path | None) -> Callable[[Any, Any], Any] | None:
    """For a NeRF-decoder encoder: (flat latent [D], cameras [V,3,4]) -> uint8 [V,H,W,3] images
    rendered by the pretrain artifact's decoder at the frozen checkpoint; else None.

    The pretrain artifact is the freeze artifact's input in the same store (a frozen encoder
    outside a store, as in unit tests, gets no reconstruction row)."""
    if encoder_dir is None:
        return None
    import numpy as np
    import torch

    from nerfrl.models.decoders import DECODERS
    from nerfrl.models.train import load_checkpoint

    meta = json.loads((encoder_dir / "encoder.json").read_text())
    if DECODERS[meta["decoder"]].kind != "nerf":
        return None
    manifest = encoder_dir / "manifest.json"
    if not manifest.is_file():
        return None
    pretrain_id = json.loads(manifest.read_text())["inputs"]["pretrain"]
    pre = encoder_dir.parent.parent / "pretrain" / pretrain_id
    model, _, _ = load_checkpoint(pre, str(meta["checkpoint"]))
    m_lat, k = model.encoder.m_lat, model.encoder.k

    @torch.no_grad()
    def render(z: np.ndarray, cameras: np.ndarray) -> np.ndarray:
        zz = torch.from_numpy(z).reshape(1, m_lat, k)
        img = model.decoder.reconstruct(zz, torch.from_numpy(cameras)[None])[0]
        return (img.clamp(0, 1).numpy() * 255).round().astype(np.uint8)

    return render


def rollouts(cfg: Config, venv: Any, ppo_dir: Path, random_policy: bool,
             recon: Callable[[Any, Any], Any] | None = None,
             ) -> tuple[int, list[Any], dict[int, list[Any]]]:
    """(checkpoint step, test episodes, GIF frames of the first cfg.video episodes)."""
    import numpy as np

    from nerfrl.rl.evaluate import TEST_SEED_BASE, random_actor, run_episodes, views_frame

    step = 0
    if random_policy:
        act = random_actor(venv, cfg.seed)
    else:
        from stable_baselines3 import PPO

        step, path = select_checkpoint(ppo_dir, cfg.checkpoint)
        model = PPO.load(path, device="cpu")

        def act(obs: np.ndarray) -> np.ndarray:
            return model.predict(obs, deterministic=True)[0]

    frames: dict[int, list[np.ndarray]] = {i: [] for i in range(cfg.video)}

    def record(start: int, active: np.ndarray) -> None:
        """Views; under mask perturbation also the views cut to the masks the encoder got; for
        NeRF encoders the reconstruction from the latent the policy acted on."""
        masks = getattr(venv.featurizer, "last_masks", None)
        latents = getattr(venv.featurizer, "last_latents", None)
        for i in active:
            if start + i < cfg.video:
                img = venv.last_raw["images"][i]
                v = len(img) if masks is None else masks.shape[1]
                img = img[:v]
                seen = rendered = None
                if cfg.mask_perturb != "none" and masks is not None:
                    seen = img * masks[i].any(axis=1)[..., None].astype(np.uint8)
                if recon is not None and latents is not None:
                    rendered = recon(latents[i], venv.last_raw["cameras"][i][:v])
                frames[start + i].append(views_frame(img, seen, rendered))

    first = TEST_SEED_BASE + 10_000 * cfg.seed
    eps = run_episodes(venv, act, first, cfg.episodes, record if cfg.video else None)
    return step, eps, frames


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict[str, float | int | str]:
    """Roll the policy out on the test seeds and summarise success with a 95% Wilson interval."""
    from nerfrl.models.train import resolve_device
    from nerfrl.rl.evaluate import PERTURBATIONS, MaskPerturbation, Summary, write_gif
    from nerfrl.rl.ppo import NerfrlEnvFn, make_vec_env, one_torch_thread
    from nerfrl.rl.wrapper import EncodingVecEnv
    from nerfrl.stages.ppo import Config as PPOConfig
    from nerfrl.stages.ppo import build_featurizer, env_kwargs

    if cfg.mask_perturb not in PERTURBATIONS:
        raise ValueError(f"mask_perturb must be one of {sorted(PERTURBATIONS)}")
    ppo_dir = Path(inputs["policy"])
    meta = json.loads((ppo_dir / "ppo.json").read_text())
    pcfg = PPOConfig(**meta["config"])
    encoder_dir = encoder_dir_of(ppo_dir, inputs)
    n_patches = PERTURBATIONS[cfg.mask_perturb]
    if n_patches and encoder_dir is None:
        raise ValueError("mask perturbations need an encoder policy (state policies see no masks)")
    perturb = MaskPerturbation(n_patches, cfg.patch_frac, cfg.seed) if n_patches else None
    featurizer = build_featurizer(pcfg, encoder_dir, str(resolve_device(cfg.device)), perturb)
    keep = ("images",) if cfg.video else ()
    keys = tuple(dict.fromkeys(featurizer.keys + keep))
    env_fn = NerfrlEnvFn(pcfg.env, tuple(sorted(env_kwargs(pcfg).items())), keys)
    venv = EncodingVecEnv(make_vec_env(env_fn, cfg.n_envs), featurizer, keep)
    try:
        with one_torch_thread():
            recon = reconstructor(encoder_dir) if cfg.video else None
            step, eps, frames = rollouts(cfg, venv, ppo_dir, pcfg.state == "random", recon)
    finally:
        venv.close()
    if cfg.video:
        (out_dir / "videos").mkdir()
        for i, fr in frames.items():
            write_gif(fr, out_dir / "videos" / f"episode_{i:03d}.gif")
    with (out_dir / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["seed", "success", "ret", "length"])
        writer.writeheader()
        writer.writerows(asdict(e) for e in eps)
    summary = Summary.of(eps)
    metrics = {**asdict(summary), "checkpoint_step": step, "mask_perturb": cfg.mask_perturb,
               "method": meta["method"], "env": pcfg.env}
    (out_dir / "eval.json").write_text(json.dumps(metrics, indent=1))
    return metrics
