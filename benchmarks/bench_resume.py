"""What a ppo resume point costs against the rollout it follows, one run.

The ppo stage writes a resume point (nerfrl.rl.resume) at every rollout boundary, so a killed run
goes on from its last rollout. Measured: the seconds of SB3 PPO's first rollout and update on mug
keypoints (the cheapest PPO the studies run: no rendering), 2 envs in worker processes, against
the seconds of `ResumePoint.of(model).write(folder)` (median of --repeats). Floor: a point costs
at most 2% of that rollout; encoder rollouts take longer, so less there. Exits 1 below the floor.

    python benchmarks/bench_resume.py [--env mug] [--n-steps 2048] [--repeats 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import report
from stable_baselines3 import PPO

from nerfrl.rl.policy import env_kwargs, make_featurizer
from nerfrl.rl.ppo import NerfrlEnvFn, featurized_vec_env
from nerfrl.rl.resume import RESUME_FILE, ResumePoint

FLOOR = 0.02


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="mug")
    p.add_argument("--n-steps", type=int, default=2048)
    p.add_argument("--repeats", type=int, default=10)
    args = p.parse_args()
    kw = env_kwargs(4, 64, False, "keypoints", "all")
    feats = make_featurizer(args.env, "keypoints", kw, None, "cpu", False)
    venv = featurized_vec_env(
        NerfrlEnvFn(args.env, tuple(sorted(kw.items())), feats.keys), feats, 2
    )
    try:
        model = PPO("MlpPolicy", venv, n_steps=args.n_steps, seed=0, device="cpu", verbose=0)
        t = time.perf_counter()
        model.learn(2 * args.n_steps)
        rollout = time.perf_counter() - t
        with tempfile.TemporaryDirectory() as d:
            times = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                ResumePoint.of(model, {"num_timesteps": model.num_timesteps}).write(Path(d), 1)
                times.append(time.perf_counter() - t)
            size = (Path(d) / RESUME_FILE).stat().st_size
    finally:
        venv.close()
    point = float(np.median(times))
    share = point / rollout
    ok = share <= FLOOR
    print(
        f"resume point on {args.env}: {point * 1e3:.1f} ms, {size / 1e3:.0f} kB; a "
        f"{2 * args.n_steps}-step rollout and update {rollout:.2f} s; share {share:.2%} "
        f"(floor {FLOOR:.0%}): {'ok' if ok else 'FAIL'}",
        flush=True,
    )
    report(
        "resume",
        {"env": args.env, "point_s": point, "rollout_s": rollout, "share": share, "ok": ok},
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
