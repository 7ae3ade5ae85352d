"""PPO throughput with an image encoder in the loop vs the same PPO on state keypoints.

Floor (issue `ppo`): env steps/s with the image encoder >= 25% of keypoints, where the keypoint
environments do the same work as the image run's (render the views and send them through the
pipes), so the ratio is the encoder's cost in the loop. Also reported: keypoints as `nerfrl ppo
--state keypoints` runs them, without rendering ("keypoints, lean"). All runs: push env, SB3
default PPO except a shorter rollout (--n-steps, same for all, so a CPU run ends in about a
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
from common import report

from nerfrl.rl.ppo import NerfrlEnvFn, TrainSettings, train
from nerfrl.rl.wrapper import EncoderFeatures, StateFeatures

FLOOR = 0.25


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4096)
    ap.add_argument("--n-steps", type=int, default=256, help="PPO rollout per env (SB3: 2048)")
    ap.add_argument("--n-envs", default="2,8", help="comma-separated env counts to measure")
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
    print(f"PPO on push, n_steps={args.n_steps} per env, encoder device={args.device}, "
          f"cores={len(os.sched_getaffinity(0))}")
    print(f"{'n_envs':>6} {'policy input':<17} {'steps':>7} {'seconds':>8} {'steps/s':>9}")
    results: dict[str, object] = {"device": args.device, "floor": FLOOR}
    ok = False
    for n_envs in (int(n) for n in args.n_envs.split(",")):
        rates = {}
        keypoints, image = StateFeatures("keypoints", 27), EncoderFeatures(encoder)
        for name, feats, observe in (
                ("keypoints, lean", keypoints, keypoints.keys),
                ("keypoints", keypoints, image.keys + keypoints.keys),
                ("image encoder", image, image.keys)):
            with tempfile.TemporaryDirectory() as tmp:
                res = train(NerfrlEnvFn("push", kw, observe), feats, s, Path(tmp), n_envs,
                            progress=False)
            rates[name] = res.steps_per_s
            print(f"{n_envs:>6} {name:<17} {res.steps:>7} {res.train_seconds:>8.1f} "
                  f"{res.steps_per_s:>9.1f}", flush=True)
        ratio = rates["image encoder"] / rates["keypoints"]
        lean = rates["image encoder"] / rates["keypoints, lean"]
        ok |= ratio >= FLOOR
        print(f"{n_envs:>6} ratio image/keypoints = {ratio:.3f} (floor {FLOOR}); "
              f"image/keypoints-lean = {lean:.3f}")
        results[f"n_envs_{n_envs}"] = {"keypoints_steps_per_s": rates["keypoints"],
                                       "keypoints_lean_steps_per_s": rates["keypoints, lean"],
                                       "image_steps_per_s": rates["image encoder"],
                                       "ratio": ratio, "ratio_lean": lean}
    print(f"floor (best n_envs): {'PASS' if ok else 'FAIL'}")
    report("rl", {**results, "ok": ok})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
