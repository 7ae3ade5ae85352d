"""PPO throughput with the `cpu`-preset image encoder in the loop, against what its parts allow.

Issue "the paper's comparison on this CPU", speed in the loop, measured in one run on door:
- the parts: keypoint PPO whose envs do the image run's env work (render the views and send
  them through the pipes) gives the time of an env step with rendering plus a state-PPO step;
  the frozen encoder's forward on a batch of n_envs observations gives its time per
  observation. Their sum is the fastest the encoder loop can go: floor 0.8 of that rate.
- keypoint PPO as `nerfrl ppo --state keypoints` runs it (no rendering, "keypoints, lean"):
  the encoder loop must reach 0.15 of it.
The encoder is nerfrl.models' image encoder built from the pretrain stage's `cpu` preset for
door (a flattened 4-layer CNN map at 64 px, GroupNorm), random weights, wrapped in
FrozenEncoder exactly as a `freeze` output. SB3 default PPO except a shorter rollout
(--n-steps, same for all runs), evaluation time excluded. Exits 1 when a floor is missed.

    python benchmarks/bench_rl.py [--steps 4096] [--n-steps 256] [--n-envs 2,8] [--device cpu]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from common import report

from nerfrl import stages
from nerfrl.envs import ENVS
from nerfrl.models import build_encoder, encoder_kwargs
from nerfrl.models.data import DataSpec
from nerfrl.models.frozen import FrozenEncoder
from nerfrl.rl.ppo import NerfrlEnvFn, TrainSettings, train
from nerfrl.rl.wrapper import EncoderFeatures, StateFeatures

ENV = "door"
PARTS_FLOOR, LEAN_FLOOR = 0.8, 0.15


def study_encoder(device: str) -> FrozenEncoder:
    """The cpu preset's comp.+image encoder for door, random weights, frozen."""
    env = ENVS[ENV]
    spec = DataSpec(ENV, env.objects, 4, (64, 64), env.workspace, False, 0)
    cfg = stages.load("pretrain").make_config("cpu", env=ENV)
    torch.manual_seed(0)
    encoder = build_encoder("image", encoder_kwargs(cfg, spec))
    meta = {"env": ENV, "objects": list(env.objects), "views": 4, "res": [64, 64]}
    return FrozenEncoder(encoder, meta, device)


def encode_ms_per_obs(encoder: FrozenEncoder, batch: int, seconds: float = 3.0) -> float:
    """Forward time per observation at the loop's batch size (one call per vec-env step)."""
    m = len(encoder.spec["objects"])
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (batch, 4, 64, 64, 3), dtype=np.uint8)
    masks = rng.random((batch, 4, m, 64, 64)) > 0.9
    cams = rng.random((batch, 4, 3, 4)).astype(np.float32)
    encoder.encode(images, masks, cams)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        encoder.encode(images, masks, cams)
        n += 1
    return (time.perf_counter() - t0) / n / batch * 1000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4096)
    ap.add_argument("--n-steps", type=int, default=256, help="PPO rollout per env (SB3: 2048)")
    ap.add_argument("--n-envs", default="2,8", help="comma-separated env counts to measure")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args()
    encoder = study_encoder(args.device)
    kw = (("res", 64), ("single_shape", False), ("views", 4))
    s = TrainSettings.of(stages.load("ppo").make_config(
        None, env=ENV, steps=args.steps, eval_every=10**9, eval_episodes=1,
        checkpoint_every=10**9, n_steps=args.n_steps))  # fmt: skip
    print(f"PPO on {ENV}, n_steps={args.n_steps} per env, encoder device={args.device}, "
          f"cores={len(os.sched_getaffinity(0))}")
    print(f"{'n_envs':>6} {'policy input':<17} {'steps':>7} {'seconds':>8} {'steps/s':>9}")
    results: dict[str, object] = {"device": args.device, "env": ENV,
                                  "floors": {"parts": PARTS_FLOOR, "lean": LEAN_FLOOR}}
    ok = False
    dim = int(np.prod(ENVS[ENV](views=1, res=8).observation_space["keypoints"].shape))
    for n_envs in (int(n) for n in args.n_envs.split(",")):
        rates = {}
        keypoints, image = StateFeatures("keypoints", dim), EncoderFeatures(encoder)
        for name, feats, observe in (
                ("keypoints, lean", keypoints, keypoints.keys),
                ("keypoints", keypoints, image.keys + keypoints.keys),
                ("image encoder", image, image.keys)):
            with tempfile.TemporaryDirectory() as tmp:
                res = train(NerfrlEnvFn(ENV, kw, observe), feats, s, Path(tmp), n_envs,
                            progress=False)
            rates[name] = res.steps_per_s
            print(f"{n_envs:>6} {name:<17} {res.steps:>7} {res.train_seconds:>8.1f} "
                  f"{res.steps_per_s:>9.1f}", flush=True)
        enc_ms = encode_ms_per_obs(encoder, n_envs)
        parts = 1000 / (1000 / rates["keypoints"] + enc_ms)
        of_parts = rates["image encoder"] / parts
        lean = rates["image encoder"] / rates["keypoints, lean"]
        ok |= of_parts >= PARTS_FLOOR and lean >= LEAN_FLOOR
        print(f"{n_envs:>6} encoder {enc_ms:.2f} ms/obs; parts allow {parts:.1f} steps/s: "
              f"measured {of_parts:.2f} of it (floor {PARTS_FLOOR}); "
              f"{lean:.3f} of keypoints as nerfrl runs them (floor {LEAN_FLOOR})")
        results[f"n_envs_{n_envs}"] = {"keypoints_steps_per_s": rates["keypoints"],
                                       "keypoints_lean_steps_per_s": rates["keypoints, lean"],
                                       "image_steps_per_s": rates["image encoder"],
                                       "encoder_ms_per_obs": enc_ms, "parts_steps_per_s": parts,
                                       "of_parts": of_parts, "of_lean": lean}  # fmt: skip
    print(f"floors (best n_envs): {'PASS' if ok else 'FAIL'}")
    report("rl", {**results, "ok": ok})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
