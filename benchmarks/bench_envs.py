"""Environment speed and solvability benchmark (all numbers measured in this one run).

Floor: one step of every env (a mug step includes its virtual drop) with a full 4-view 64x64
observation (RGB + masks, physics included) must cost at most 1.5x a bare 4-view RGB +
segmentation render of a minimal two-body scene with the naive `mujoco.Renderer`; and `collect`
with two workers must make a 2048-sample dataset at least 1.7x as fast as with one. Exits 1
when a floor fails.

    MUJOCO_GL=egl python benchmarks/bench_envs.py [--episodes 30] [--collect 2048]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from common import report  # noqa: E402

from nerfrl.envs import ENVS, make  # noqa: E402
from nerfrl.envs.scene import cameras_xml  # noqa: E402

FLOOR = 1.5
COLLECT_FLOOR = 1.7  # two collect workers vs one
VIEWS, RES = 4, 64


def best_ms(fn: Callable[[], object], n: int, repeats: int = 5) -> float:
    """Fastest mean over `repeats` runs of n calls (ms): the machine is shared."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t) / n * 1e3)
    return min(times)


def naive_ms(fast_visuals: bool) -> float:
    """4 views RGB + segmentation of a plane, a box and a sphere with mujoco.Renderer."""
    quality = '<visual><quality shadowsize="0" offsamples="0"/></visual>' if fast_visuals else ""
    xml = f"""<mujoco>{quality}<worldbody><light pos="0 0 1.5" dir="0 0 -1"/>
    <geom type="plane" size="1 1 .1"/>
    <body name="a" pos="0 0 .03"><freejoint/><geom type="box" size=".03 .03 .03"/></body>
    <body name="b" mocap="true" pos=".1 0 .03"><geom type="sphere" size=".02"/></body>
    {cameras_xml(VIEWS, np.zeros(3), 0.5, False, (0.0, 360.0))}</worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, RES, RES)

    def obs() -> None:
        for cam in range(VIEWS):
            renderer.update_scene(data, camera=cam)
            renderer.render()
        renderer.enable_segmentation_rendering()
        for cam in range(VIEWS):
            renderer.update_scene(data, camera=cam)
            renderer.render()
        renderer.disable_segmentation_rendering()

    ms = best_ms(obs, 200)
    renderer.close()
    return ms


def step_ms(name: str, default_visuals: bool = False) -> float:
    """One env step with a random action and the full observation."""
    env = make(name, views=VIEWS, res=RES)
    env.reset(seed=0)
    if default_visuals:  # MuJoCo's defaults: 4096 shadow map, 4x multisampling, shadows
        env.model.vis.quality.shadowsize = 4096
        env.model.vis.quality.offsamples = 4
        env.model.light_castshadow[:] = 1
        env.renderer.set_model(env.model, env.cam_ids, env.geom_obj)
    env.action_space.seed(0)

    def step() -> None:
        if env.step(env.action_space.sample())[2]:
            env.reset()

    ms = best_ms(step, 100)
    env.close()
    return ms


def success_rates(name: str, episodes: int) -> tuple[float, float, float]:
    """Oracle success, random success, oracle mean episode length."""
    env = make(name, views=1, res=16)
    env.action_space.seed(0)
    out, lengths = [], []
    for policy in ("oracle", "random"):
        wins = 0.0
        for ep in range(episodes):
            env.reset(seed=10_000 + ep)
            steps, done = 0, False
            while not done:  # the env truncates at max_steps
                a = env.oracle_action() if policy == "oracle" else env.action_space.sample()
                _, r, term, trunc, _ = env.step(a)
                steps, done = steps + 1, term or trunc
            wins += r
            if policy == "oracle":
                lengths.append(steps)
        out.append(wins / episodes)
    env.close()
    return out[0], out[1], float(np.mean(lengths))


def drop_costs() -> dict[str, float]:
    """Cost (ms) of the mug's virtual drop: random states, states near the hang pose."""
    env = make("mug", views=1, res=16)
    rng = np.random.default_rng(0)
    near, anywhere = [], []
    for ep in range(20):
        env.reset(seed=ep)
        lo, hi = env.bounds()
        target = env.hang_target()
        for _ in range(10):
            if env.place(target + rng.normal(0, 0.012, 3)):
                t = time.perf_counter()
                env.hangs()
                near.append(time.perf_counter() - t)
            if env.place(rng.uniform(lo, hi)):
                t = time.perf_counter()
                env.hangs()
                anywhere.append(time.perf_counter() - t)
    env.close()
    return {"near hook": 1e3 * float(np.mean(near)), "uniform": 1e3 * float(np.mean(anywhere))}


def collect_rate(name: str, n: int, workers: int) -> float:
    from nerfrl.stages import collect

    with tempfile.TemporaryDirectory() as d:
        cfg = collect.Config(env=name, n=n, workers=workers)
        return float(collect.run(cfg, {}, Path(d))["obs_per_s"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument(
        "--collect",
        type=int,
        default=2048,
        help="samples per collect run (a dataset, not the workers' start-up)",
    )
    args = parser.parse_args()

    base = naive_ms(fast_visuals=True)
    base_default = naive_ms(fast_visuals=False)
    print(
        f"naive mujoco.Renderer, {VIEWS} views {RES}x{RES} RGB+seg, minimal scene: "
        f"{base:.2f} ms (no shadows/MSAA), {base_default:.2f} ms (MuJoCo default visuals)"
    )
    print(
        f"floor: env step <= {FLOOR} x {base:.2f} = {FLOOR * base:.2f} ms "
        "(every env; a mug step includes its virtual drop)\n"
    )
    header = (
        f"{'env':6} {'step ms':>8} {'obs/s':>7} {'x naive':>8} {'default vis ms':>15} "
        f"{'x default':>9} {'oracle':>7} {'random':>7} {'oracle len':>10} "
        f"{'collect/s w1':>12} {'w2':>6} {'w2/w1':>6}  floor"
    )
    print(header)
    ok = True
    results: dict[str, object] = {
        "naive_render_ms": base,
        "naive_default_visuals_ms": base_default,
        "floor_ms": FLOOR * base,
    }
    for name in ENVS:
        ms = step_ms(name)
        ms_default = step_ms(name, default_visuals=True)
        oracle, random, length = success_rates(name, args.episodes)
        c1 = collect_rate(name, args.collect, 1)
        c2 = collect_rate(name, args.collect, 2)
        passed = ms <= FLOOR * base and c2 >= COLLECT_FLOOR * c1
        ok &= passed
        verdict = "pass" if passed else "FAIL"
        print(
            f"{name:6} {ms:8.2f} {1e3 / ms:7.0f} {ms / base:8.2f} {ms_default:15.2f} "
            f"{ms_default / ms:9.2f} {oracle:7.2f} {random:7.2f} {length:10.1f} "
            f"{c1:12.0f} {c2:6.0f} {c2 / c1:6.2f}  {verdict}",
            flush=True,
        )
        results[name] = {
            "step_ms": ms,
            "obs_per_s": 1e3 / ms,
            "x_naive": ms / base,
            "default_visuals_step_ms": ms_default,
            "oracle_success": oracle,
            "random_success": random,
            "oracle_episode_len": length,
            "collect_obs_per_s_1_worker": c1,
            "collect_obs_per_s_2_workers": c2,
            "collect_speedup_2_workers": c2 / c1,
            "floor_passed": passed,
        }
    costs = drop_costs()
    print(
        "\nmug virtual drop cost per call: "
        + ", ".join(f"{k} {v:.2f} ms" for k, v in costs.items())
    )
    print(
        f"success rates over {args.episodes} episodes each; 'x default' = step time with "
        "MuJoCo's default visuals / step time with ours"
    )
    report("envs", {**results, "mug_drop_ms": costs, "episodes": args.episodes, "ok": ok})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
