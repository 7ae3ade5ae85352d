"""PPO throughput with each env's `cpu`-preset image encoder in the loop, against keypoint PPO
doing the same environment work (render the views, send them through the pipes), one run.

The PPO row of `make bench` (docs/speed.md): per env, steps/s of PPO on the frozen encoder's
latents (encoded in the env workers, as `nerfrl ppo` runs it on a CPU) over steps/s of keypoint
PPO with rendering at the same n_envs, both cores; floor 0.5. On door the encoder also runs the
old way (one batched forward in the main process) to show what encoding in the workers buys.
Encoders: nerfrl.models' image encoder built from the pretrain stage's `cpu` preset for the env,
random weights, wrapped in FrozenEncoder exactly as a `freeze` output. SB3 default PPO except a
shorter rollout (--n-steps, the same for all runs), evaluation time excluded; each input runs
--repeats times, interleaved, and the medians are compared (the keypoint rate alone moves
between runs minutes apart on a quiet machine: docs/speed.md). Exits 1 when a floor is missed.

    python benchmarks/bench_rl.py [--envs door,push,mug] [--steps 4096] [--n-steps 256]
                                  [--n-envs 2] [--device cpu] [--cnn-width 32]
                                  [--repeats 3]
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

FLOOR = 0.5


class MainProcessFeatures(EncoderFeatures):
    """The encoder batched in the main process while the workers wait (the loop before)."""

    @property
    def in_workers(self) -> bool:
        return False


def study_encoder(env_name: str, device: str, cnn_width: int | None = None) -> FrozenEncoder:
    """The cpu preset's comp.+image encoder for the env (at another convnet width, to compare
    against one), random weights, frozen."""
    env = ENVS[env_name]
    spec = DataSpec(env_name, env.objects, 4, (64, 64), env.workspace, False, 0)
    cfg = stages.load("pretrain").make_config("cpu", env=env_name, cnn_width=cnn_width)
    torch.manual_seed(0)
    encoder = build_encoder("image", encoder_kwargs(cfg, spec))
    meta = {"env": env_name, "objects": list(env.objects), "views": 4, "res": [64, 64]}
    return FrozenEncoder(encoder, meta, device)


def encode_ms_per_obs(encoder: FrozenEncoder, batch: int, seconds: float = 3.0) -> float:
    """Forward time per observation at a batch size (one call per vec-env step)."""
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
    ap.add_argument("--envs", default="door,push,mug", help="comma-separated environments")
    ap.add_argument("--steps", type=int, default=4096)
    ap.add_argument("--n-steps", type=int, default=256, help="PPO rollout per env (SB3: 2048)")
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--cnn-width", type=int, help="the encoder at this width (default: preset's)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each input; medians compared")
    args = ap.parse_args()
    kw = (("res", 64), ("single_shape", False), ("views", 4))
    s = TrainSettings.of(
        stages.load("ppo").make_config(
            None,
            steps=args.steps,
            eval_every=10**9,
            eval_episodes=1,
            checkpoint_every=10**9,
            n_steps=args.n_steps,
        )
    )
    print(
        f"PPO, n_envs={args.n_envs}, n_steps={args.n_steps} per env, encoder device="
        f"{args.device}, cores={len(os.sched_getaffinity(0))}"
    )
    print(f"{'env':<6} {'policy input':<30} {'steps':>7} {'seconds':>8} {'steps/s':>9}")
    results: dict[str, object] = {"device": args.device, "n_envs": args.n_envs, "floor": FLOOR}
    ok = True
    for env in args.envs.split(","):
        encoder = study_encoder(env, args.device, args.cnn_width)
        dim = int(np.prod(ENVS[env](views=1, res=8).observation_space["keypoints"].shape))
        keypoints, image = StateFeatures("keypoints", dim), EncoderFeatures(encoder)
        runs = [
            ("keypoints, with rendering", keypoints, image.keys + keypoints.keys),
            ("image encoder, in the workers", image, image.keys),
        ]
        if env == "door":
            runs.append(("image encoder, main process", MainProcessFeatures(encoder), image.keys))
        measured: dict[str, list[float]] = {}
        for _ in range(args.repeats):  # interleaved, so a slow minute of the machine hits all
            for name, feats, observe in runs:
                with tempfile.TemporaryDirectory() as tmp:
                    res = train(
                        NerfrlEnvFn(env, kw, observe),
                        feats,
                        s,
                        Path(tmp),
                        args.n_envs,
                        progress=False,
                    )
                measured.setdefault(name, []).append(res.steps_per_s)
                print(
                    f"{env:<6} {name:<30} {res.steps:>7} {res.train_seconds:>8.1f} "
                    f"{res.steps_per_s:>9.1f}",
                    flush=True,
                )
        rates = {name: float(np.median(v)) for name, v in measured.items()}
        encoder.threads = 1
        enc_ms = encode_ms_per_obs(encoder, 1)
        ratio = rates["image encoder, in the workers"] / rates["keypoints, with rendering"]
        ok &= ratio >= FLOOR
        row = {
            "runs_steps_per_s": measured,
            "keypoints_render_steps_per_s": rates["keypoints, with rendering"],
            "encoder_steps_per_s": rates["image encoder, in the workers"],
            "encoder_ms_per_obs_one_thread": enc_ms,
            "of_keypoints": ratio,
        }
        line = f"{env:<6} encoder {enc_ms:.2f} ms/obs on one thread; {ratio:.2f} of keypoint PPO"
        if "image encoder, main process" in rates:
            row["main_process_steps_per_s"] = rates["image encoder, main process"]
            gain = rates["image encoder, in the workers"] / rates["image encoder, main process"]
            row["workers_over_main"] = gain
            line += f"; in the workers {gain:.2f}x the main-process loop"
        print(f"{line} (floor {FLOOR})", flush=True)
        results[env] = row
    print(f"floor: {'PASS' if ok else 'FAIL'}")
    report("rl", {**results, "ok": ok})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
