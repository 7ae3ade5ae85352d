"""PPO throughput with an image encoder in the loop vs the same PPO on state keypoints.

Floor (issue `ppo`): env steps/s with the image encoder >= 25% of keypoints. Both runs: push env,
SB3 default PPO except a shorter rollout (--n-steps, same for both, so a CPU run ends in about a
minute), n_envs worker processes, evaluation time excluded. The image
encoder is nerfrl.models' ImageEncoder (compositional, ResNet-18) with random weights, wrapped
in nerfrl.models.frozen.FrozenEncoder (eval mode, no gradients) exactly as a `freeze` output.
Prints a table; exits 1 when the floor is missed.

    python benchmarks/bench_rl.py [--steps 2048] [--n-steps 512] [--n-envs 2] [--device cpu]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import torch

from nerfrl.rl.ppo import NerfrlEnvFn, TrainSettings, train
from nerfrl.rl.wrapper import EncoderFeatures, StateFeatures

FLOOR = 0.25


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2048)
    ap.add_argument("--n-steps", type=int, default=512, help="PPO rollout per env (SB3: 2048)")
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args()
    from nerfrl.models.encoders.image import ImageEncoder
    from nerfrl.models.frozen import FrozenEncoder

    torch.manual_seed(0)
    spec = {"env": "push", "objects": ["box", "pusher"], "views": 4, "res": [64, 64]}
    encoder = FrozenEncoder(ImageEncoder(objects=2, res=(64, 64)), spec, args.device)
    kw = (("res", 64), ("single_shape", False), ("views", 4))
    s = TrainSettings(steps=args.steps, eval_every=10**9, eval_episodes=1,
                      checkpoint_every=10**9, n_steps=args.n_steps)
    rows = []
    for name, feats in (("keypoints", StateFeatures("keypoints", 27)),
                        ("image encoder", EncoderFeatures(encoder))):
        with tempfile.TemporaryDirectory() as tmp:
            res = train(NerfrlEnvFn("push", kw, feats.keys), feats, s, Path(tmp), args.n_envs,
                        progress=False)
        rows.append((name, res.steps, res.train_seconds, res.steps_per_s))
    ratio = rows[1][3] / rows[0][3]
    print(f"PPO on push, n_envs={args.n_envs}, n_steps={args.n_steps}, "
          f"encoder device={args.device}, cores={len(os.sched_getaffinity(0))}")
    print(f"{'policy input':<15} {'steps':>7} {'seconds':>8} {'steps/s':>9}")
    for name, steps, sec, sps in rows:
        print(f"{name:<15} {steps:>7} {sec:>8.1f} {sps:>9.1f}")
    ok = ratio >= FLOOR
    print(f"ratio image/keypoints = {ratio:.3f} (floor {FLOOR}): {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
