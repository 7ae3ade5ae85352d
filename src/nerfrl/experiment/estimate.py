"""How long a plan will take on this machine, from a few seconds of measurement.

Each node's work is counted from its config in units it repeats, and each unit is timed here
once per distinct setting: an environment step (rendering, and the encoder's forward on its
observation, in one loop, as a PPO worker runs them), a pretrain step on one thread and on
every core, a representation report and its probes, and a few short rollouts and updates of
SB3's PPO; a PPO run whose row (its method's other seeds or budgets) has finished runs in the
store is priced from their wall time per step instead. The nodes are then laid out on the run's
cores in the runner's order. Work that takes seconds whatever the size (process starts,
compare, render, the page) is not counted, nor the meshes of a report or the pipes between
PPO's worker processes.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nerfrl.experiment.execute import ready_in_order
from nerfrl.experiment.plan import Node, Plan
from nerfrl.stages import split_params
from nerfrl.store import Store

SCHEDULE = frozenset({"epochs", "steps", "checkpoints", "report_every", "seed"})
"""Pretrain fields that decide how many steps and reports there are, not what one costs."""
PILOT_SAMPLES = 12
"""Observations rendered for the pilot dataset that pretrain steps and reports are timed on."""
PILOT_ROLLOUT = 32
"""Steps per environment of each of the three rollouts PPO's loop is timed on."""


def timed(fn: Callable[[], Any], repeats: int = 3, warm: bool = True) -> float:
    """Seconds of one call of `fn`, the fastest of `repeats` (after a warm-up call)."""
    if warm:
        fn()
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


@dataclass
class Work:
    """A node's expected cost on one core: `serial` seconds, plus `parallel` seconds that up to
    `width` cores share (PPO's environment workers, pretrain's torch threads)."""

    serial: float = 0.0
    parallel: float = 0.0
    width: float = 1.0

    def seconds(self, cores: float) -> float:
        """Its wall seconds on `cores` cores (a fraction: a core it shares)."""
        return self.serial / min(1.0, cores) + self.parallel / min(self.width, cores)


@dataclass
class Meter:
    """Unit costs measured on this machine, each once per distinct setting."""

    cache: dict[tuple, Any] = field(default_factory=dict)
    pilots: dict[str, Any] = field(default_factory=dict)
    spent: float = 0.0
    store: Store | None = None
    """Where finished runs price the runs of their rows (`past`)."""
    priced: int = 0
    """PPO runs priced from finished runs of their rows."""
    rows: dict[str, list[float]] | None = None
    """The store's finished ppo runs, their wall seconds per step by row (read once)."""

    def past(self, node: Node) -> float | None:
        """Wall seconds per step of the store's finished ppo runs of `node`'s row (the same
        parameters and inputs but for seed and step budget), their median; None where there
        are none. A run's cost follows what its policy does, which timing random actions cannot
        see: mug keypoint PPO ran at 1,064 steps/s in a 24,576-step run and at 370-480 over
        1M-step runs (docs/rl.md)."""
        if self.store is None:
            return None
        if self.rows is None:
            self.rows = {}
            for a in self.store.artifacts("ppo"):
                m = a.manifest
                metrics = m.get("metrics", {})
                # the wall time of a resumed run's last attempt covers the steps after its resume
                steps = metrics.get("steps", 0) - metrics.get("resumed_from", 0)
                if steps > 0 and m.get("wall_time_s"):
                    row = _row(m["params"], m["inputs"])
                    self.rows.setdefault(row, []).append(m["wall_time_s"] / steps)
        params, _ = split_params(node.cfg)
        found = self.rows.get(_row(params, {s: n.id for s, n in node.inputs.items()}))
        return float(np.median(found)) if found else None

    def left(self, node: Node) -> float:
        """The share of a ppo run still to run: all of it, or what a killed attempt's resume
        point leaves."""
        status = None if self.store is None else self.store.resume_status(node.id)
        return 1.0 if not status else max(0.0, 1.0 - status["step"] / max(status["of"], 1))

    def _once(self, key: tuple, measure: Callable[[], Any]) -> Any:
        if key not in self.cache:
            from nerfrl.rl.ppo import one_torch_thread

            t = time.perf_counter()
            with one_torch_thread():
                self.cache[key] = measure()
            self.spent += time.perf_counter() - t
        return self.cache[key]

    def env_step(
        self, env: str, kwargs: dict[str, Any], keys: tuple[str, ...], pretrain: Node | None = None
    ) -> float:
        """Seconds of one environment step observing `keys` (rendering only for images), and
        with `pretrain`, its encoder's forward on each observation in the same loop (as a PPO
        worker runs both: the forward is slower after a render than alone)."""

        def measure() -> float:
            import nerfrl.envs

            e = nerfrl.envs.make(env, observe=keys, **kwargs)
            e.reset(seed=0)
            rng = np.random.default_rng(0)
            featurize = self._featurizer(pretrain) if pretrain is not None else None

            def step() -> None:
                obs, _, done, _, _ = e.step(rng.uniform(-1, 1, e.action_space.shape))
                if featurize is not None:
                    featurize({k: np.asarray(obs[k])[None] for k in keys})
                if done:
                    e.reset()

            try:
                return timed(lambda: [step() for _ in range(10)]) / 10
            finally:
                e.close()

        arch = self.architecture(pretrain) if pretrain is not None else None
        key = ("step", env, tuple(sorted(kwargs.items())), keys, arch)
        return self._once(key, measure)

    def start(self) -> float:
        """Seconds a fresh interpreter takes to import what a stage needs: each node runs in
        one, and each PPO run's environment workers start in more."""

        def measure() -> float:
            import subprocess
            import sys

            code = "import torch, mujoco, stable_baselines3, zarr, nerfrl.envs"
            t = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
            return time.perf_counter() - t

        return self._once(("start",), measure)

    def collect_sample(self, data: Node) -> float:
        """Seconds of one sample of `data`, rendered by collect's own shard function."""

        def measure() -> float:
            from dataclasses import asdict

            from nerfrl.stages.collect import shard

            return timed(lambda: shard((asdict(data.cfg), 0, 16)), repeats=1, warm=False) / 16

        return self._once(("collect", data.id), measure)

    def architecture(self, pretrain: Node) -> str:
        """The encoder `pretrain` builds (its name and constructor arguments): what an encoder's
        forward costs depends on nothing else, so runs on encoders of one architecture (an
        untrained control, other seeds) share one timing."""
        from nerfrl.models.build import encoder_kwargs

        spec = self.pilot(pretrain.inputs["data"]).spec
        return json.dumps(
            [pretrain.cfg.encoder, encoder_kwargs(pretrain.cfg, spec)], sort_keys=True
        )

    def _featurizer(self, pretrain: Node) -> Callable[[dict[str, np.ndarray]], np.ndarray]:
        """The frozen encoder PPO would run, with random weights (its cost is the same)."""
        from nerfrl.models.build import build_encoder, encoder_kwargs
        from nerfrl.models.frozen import FrozenEncoder
        from nerfrl.rl.wrapper import EncoderFeatures

        ds = self.pilot(pretrain.inputs["data"])
        return EncoderFeatures(
            FrozenEncoder(
                build_encoder(pretrain.cfg.encoder, encoder_kwargs(pretrain.cfg, ds.spec)),
                {"views": ds.spec.views},
            )
        ).on_one_thread()

    def pilot(self, data: Node) -> Any:
        """A small in-memory dataset of `data`'s env rendered as its collect would."""
        if data.id not in self.pilots:
            self.pilots[data.id] = self._render_pilot(data)
        return self.pilots[data.id]

    def _render_pilot(self, data: Node) -> Any:
        import nerfrl.envs
        from nerfrl.models.data import Dataset, DataSpec
        from nerfrl.stages.collect import make_env

        c = data.cfg
        e = make_env(c)
        obs = [e.reset(seed=i)[0] for i in range(PILOT_SAMPLES)]
        e.close()
        cls = nerfrl.envs.ENVS[c.env]
        spec = DataSpec(
            c.env,
            tuple(cls.objects),
            c.views,
            c.size,
            tuple(tuple(w) for w in cls.workspace),  # type: ignore[arg-type]
            c.perturbed_views,
            PILOT_SAMPLES,
        )
        stack = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
        extra = {k: v for k, v in stack.items() if k.startswith("perturbed_")}
        return Dataset(
            spec,
            stack["images"],
            stack["masks"],
            stack["cameras"].astype(np.float32),
            np.arange(PILOT_SAMPLES),
            **extra,
            keypoints=stack["keypoints"],
            state=stack["state"],
        )

    def pretrain(self, node: Node) -> tuple[float, float, float, float]:
        """(optimiser step on one thread, report without probes, encoder forward per
        observation in batches) in seconds, and how many times faster a step runs on every
        core, for the pretrain `node`."""
        params = {k: v for k, v in split_params(node.cfg)[0].items() if k not in SCHEDULE}
        key = ("pretrain", node.inputs["data"].id, json.dumps(params, sort_keys=True, default=str))

        def measure() -> tuple[float, float, float, float]:
            import torch

            from nerfrl.models.build import build_model
            from nerfrl.models.data import to_batch
            from nerfrl.models.report import Reporter

            cfg = node.cfg
            ds = self.pilot(node.inputs["data"])
            torch.manual_seed(0)
            model = build_model(cfg, ds.spec)
            opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
            batch = to_batch(ds, np.arange(min(cfg.batch, PILOT_SAMPLES)))

            def step() -> None:
                loss, _ = model.loss(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            one = timed(step, repeats=1)
            torch.set_num_threads(len(os.sched_getaffinity(0)))
            every = timed(step, repeats=1, warm=False)
            torch.set_num_threads(1)
            half = np.arange(PILOT_SAMPLES // 2)
            reporter = Reporter(ds, half, half + len(half), samples=len(half))
            per = cfg.val_samples / len(half)
            report = timed(lambda: reporter(model, probes=False), 1, warm=False) * per
            model.eval()
            full = to_batch(ds, np.arange(PILOT_SAMPLES))
            with torch.no_grad():
                enc = timed(lambda: model.encoder(full.images, full.masks, full.cameras), 2)
            return one, report, enc / PILOT_SAMPLES, max(1.0, one / every)

        return self._once(key, measure)

    def probes(self, fit: int, test: int, dim: int, objects: int) -> float:
        """Seconds of the report's probes: every probe on every object's latent."""

        def measure() -> float:
            from nerfrl.models.report import PROBES

            rng = np.random.default_rng(0)
            x, xt, y = (
                rng.normal(size=(fit, dim)),
                rng.normal(size=(test, dim)),
                rng.normal(size=(fit, 3)),
            )
            return sum(timed(lambda f=f: f(x, y, xt), 1, warm=False) for f in PROBES.values())

        return objects * self._once(("probes", fit, test, dim), measure)

    def ppo_loop(self, p: Any, pre: Node | None) -> tuple[float, float]:
        """(seconds a PPO step costs in the main process beyond its environment's step, one
        sample's share of an update epoch), from a few short rollouts and updates of SB3's PPO
        with the run's settings, its environments in this process."""
        arch = self.architecture(pre) if pre is not None else None
        key = ("ppo", p.env, p.state, p.n_envs, p.batch_size, p.n_epochs, arch)

        def measure() -> tuple[float, float]:
            from stable_baselines3 import PPO
            from stable_baselines3.common.callbacks import BaseCallback
            from stable_baselines3.common.vec_env import DummyVecEnv

            from nerfrl.rl.policy import make_featurizer
            from nerfrl.rl.ppo import FeaturizedEnvFn, NerfrlEnvFn

            kwargs = kwargs_of(p)
            if pre is None:
                featurizer = make_featurizer(p.env, p.state, kwargs, None, "cpu")
            else:
                featurizer = self._featurizer(pre)
            env_fn = NerfrlEnvFn(p.env, tuple(sorted(kwargs.items())), featurizer.keys)
            venv = DummyVecEnv([FeaturizedEnvFn(env_fn, featurizer)] * p.n_envs)
            samples = PILOT_ROLLOUT * p.n_envs
            model = PPO(
                "MlpPolicy",
                venv,
                n_steps=PILOT_ROLLOUT,
                batch_size=min(p.batch_size, samples),
                n_epochs=p.n_epochs,
                device="cpu",
                seed=0,
            )
            marks: list[float] = []

            class Marks(BaseCallback):
                def _on_rollout_start(self) -> None:
                    marks.append(time.perf_counter())

                def _on_rollout_end(self) -> None:
                    marks.append(time.perf_counter())

                def _on_step(self) -> bool:
                    return True

            model.learn(total_timesteps=3 * samples, callback=Marks())
            marks.append(time.perf_counter())
            venv.close()
            # marks: start, end of each rollout, then the learn's end; the first rollout warms up
            rollout = (marks[3] - marks[2] + marks[5] - marks[4]) / (2 * samples)
            update = (marks[4] - marks[3] + marks[6] - marks[5]) / (2 * samples * p.n_epochs)
            return rollout, update

        rollout, update = self._once(key, measure)
        env = self.env_step(p.env, kwargs_of(p), keys_of(p), pre)
        return max(0.0, rollout - env), update


def _row(params: dict[str, Any], inputs: dict[str, str]) -> str:
    """What runs of one row (a method's seeds, at any budget) share: their other parameters."""
    rest = {k: v for k, v in params.items() if k not in ("seed", "steps")}
    return json.dumps([rest, inputs], sort_keys=True, default=str)


def kwargs_of(p: Any) -> dict[str, Any]:
    """The environment's constructor keywords of the ppo config `p`."""
    from nerfrl.rl.policy import env_kwargs

    return env_kwargs(p.views, p.res, p.single_shape, p.state, p.shapes)


def keys_of(p: Any) -> tuple[str, ...]:
    """What the environment of the ppo config `p` observes: its state vector or the views."""
    if p.state is None:
        return ("images", "masks", "cameras")
    return ("keypoints",) if p.state == "keypoints" else ("state",)


def _pretrain_of(node: Node) -> Node | None:
    """The pretrain node behind a ppo or eval node's encoder (None for state inputs)."""
    while node.stage != "pretrain":
        nxt = node.inputs.get("encoder") or node.inputs.get("policy") or node.inputs.get("pretrain")
        if nxt is None:
            return None
        node = nxt
    return node


def work_of(node: Node, meter: Meter) -> Work:
    """The node's expected cost (see the module doc for what is counted)."""
    import nerfrl.envs
    from nerfrl.models.train import checkpoint_epochs

    cfg, stage = node.cfg, node.stage
    start = meter.start()
    if stage == "collect":
        return Work(2 * start, cfg.n * meter.collect_sample(node), cfg.workers)
    if stage == "pretrain":
        step, report, encode, speedup = meter.pretrain(node)
        n = node.inputs["data"].cfg.n
        held = max(1, round(n * cfg.val_fraction))
        per_epoch = -(-(n - held) // cfg.batch)
        steps = cfg.epochs * per_epoch if cfg.steps <= 0 else min(cfg.steps, cfg.epochs * per_epoch)
        kept = len(checkpoint_epochs(tuple(cfg.checkpoints), cfg.epochs))
        reports = 1 + (kept + steps // cfg.report_every if cfg.report_every else kept) * (steps > 0)
        fit = min(2000, n - held)
        objects = len(nerfrl.envs.ENVS[node.env].objects)
        probe = meter.probes(fit, held, cfg.latent, objects) + (fit + held) * encode
        return Work(start, steps * step + reports * (report + probe), speedup)
    if stage == "freeze":
        pre = node.inputs["pretrain"]
        n = pre.inputs["data"].cfg.n
        _, _, encode, _ = meter.pretrain(pre)
        objects = len(nerfrl.envs.ENVS[node.env].objects)
        held = max(1, round(n * pre.cfg.val_fraction))
        probes = meter.probes(min(cfg.probe_fit, n - held), held, pre.cfg.latent, objects)
        return Work(start, n * encode + probes)
    if stage not in ("ppo", "eval"):
        return Work(start)
    ppo = node if stage == "ppo" else node.inputs["policy"]
    p = ppo.cfg
    trains = stage == "ppo" and p.state != "random"  # what a resume point can cut short
    left = meter.left(node) if trains else 1.0
    if trains and (per := meter.past(node)) is not None:
        meter.priced += 1
        return Work(serial=per * p.steps * left)
    pre = _pretrain_of(ppo)
    cls = nerfrl.envs.ENVS[p.env]
    per_step = meter.env_step(p.env, kwargs_of(p), keys_of(p), pre)
    max_steps = cls.max_steps
    if stage == "eval":
        return Work(2 * start, cfg.episodes * max_steps * per_step, cfg.n_envs)
    evals = p.steps // p.eval_every + 1
    rollouts = evals * p.eval_episodes * max_steps
    if p.state == "random":
        return Work(2 * start, rollouts * per_step, p.n_envs)
    main, update = meter.ppo_loop(p, pre)
    return Work(
        serial=3 * start + ((p.steps + rollouts) * main + p.steps * update * p.n_epochs) * left,
        parallel=(p.steps + rollouts) * per_step * left,
        width=p.n_envs,
    )


def layout(
    todo: list[Node],
    works: dict[str, Work],
    store: Store,
    jobs: int,
    cores: int,
    pinned: bool,
) -> float:
    """Wall seconds of running `todo` with `jobs` workers on `cores` cores, taking nodes in the
    runner's order: running jobs share the cores equally (one each when pinned)."""
    pending = {n.id: n for n in todo}
    running: dict[str, float] = {}  # node id -> fraction left
    clock = 0.0
    while pending or running:
        for n in ready_in_order(list(pending.values()), store, running)[: jobs - len(running)]:
            del pending[n.id]
            running[n.id] = 1.0
        share = 1.0 if pinned else cores / len(running)
        rate = {i: 1 / max(1e-9, works[i].seconds(share)) for i in running}
        dt = min(running[i] / rate[i] for i in running)
        clock += dt
        for i in list(running):
            running[i] -= dt * rate[i]
            if running[i] <= 1e-9:
                del running[i]
    return clock


def matmul_rate() -> float:
    """This machine's fp32 matmul GFLOP/s on every core this process may use (the figure that
    time figures are quoted with: machines of one kind differ by up to 9x in it)."""
    import torch

    n = 2048
    a, b = torch.rand(n, n), torch.rand(n, n)
    return 2 * n**3 / timed(lambda: a @ b) / 1e9


@dataclass(frozen=True)
class Expected:
    """What `estimate` found: the plan's expected wall seconds, the seconds spent timing, and
    the machine's fp32 matmul rate."""

    seconds: float
    spent: float
    gflops: float
    priced: int = 0
    """PPO runs priced from the store's finished runs of their rows, not from timings."""


def estimate(plan: Plan, store: Store, jobs: int, pinned: bool) -> Expected:
    """The expected duration of running the nodes of `plan` the store lacks."""
    t = time.perf_counter()
    gflops = matmul_rate()
    todo = [n for n in plan.nodes if store.find(n.stage, n.id) is None]
    meter = Meter(store=store)
    works = {n.id: work_of(n, meter) for n in todo}
    cores = len(os.sched_getaffinity(0))
    seconds = layout(todo, works, store, max(1, jobs), cores, pinned)
    return Expected(seconds, time.perf_counter() - t, gflops, meter.priced)
