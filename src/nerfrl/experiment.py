"""Experiments as files: expand an ``experiments/*.toml`` into a graph of stages and run it.

The plan is a list of nodes (stage, config, input nodes) whose artifact ids are known before
anything runs, because an id depends only on parameters and input ids. Shared work is shared by
construction (one dataset per environment, one encoder per method, many ppo seeds on it), and
running the plan only computes what the store lacks, so an interrupted run resumes by rerunning.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nerfrl import stages
from nerfrl.names import ENV_NAMES, METHODS
from nerfrl.stages import ConfigError, split_params
from nerfrl.store import Artifact, Store, artifact_id

STAGE_SECTIONS = ("collect", "pretrain", "freeze", "render", "ppo", "eval")
PER_METHOD = ("pretrain", "freeze", "render", "ppo")  # stages whose nodes belong to one method


@dataclass(frozen=True)
class Experiment:
    """What an experiment file says. Per-stage tables override the preset; a table inside one
    named after a method (`[ppo.keypoints]`) overrides it again for that method's nodes."""

    name: str
    envs: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    preset: str = "tiny"
    checkpoints: tuple[str, ...] = ("best",)
    mask_perturb: tuple[str, ...] = ()
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    @classmethod
    def load(cls, path: Path) -> Experiment:
        try:
            raw = tomllib.loads(Path(path).read_text())
        except OSError as e:
            raise ConfigError(f"cannot read experiment file {path}: {e.strerror}") from e
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"experiment file {path} is not valid TOML: {e}") from e
        return cls.from_dict(raw, default_name=Path(path).stem)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], default_name: str = "experiment") -> Experiment:
        known = {"name", "envs", "methods", "seeds", "preset", "checkpoints", "mask_perturb"}
        unknown = set(raw) - known - set(STAGE_SECTIONS)
        if unknown:
            raise ConfigError(
                f"experiment has unknown key(s) {', '.join(sorted(unknown))}; valid: "
                f"{', '.join(sorted(known | set(STAGE_SECTIONS)))}"
            )
        exp = cls(
            name=str(raw.get("name", default_name)),
            envs=tuple(raw.get("envs", ())),
            methods=tuple(raw.get("methods", ())),
            seeds=tuple(int(s) for s in raw.get("seeds", (0,))),
            preset=str(raw.get("preset", "tiny")),
            checkpoints=tuple(str(c) for c in raw.get("checkpoints", ("best",))),
            mask_perturb=tuple(raw.get("mask_perturb", ())),
            overrides={k: dict(raw[k]) for k in STAGE_SECTIONS if k in raw},
        )
        for env in exp.envs:
            if env not in ENV_NAMES:
                raise ConfigError(f"unknown env {env!r}; valid: {', '.join(ENV_NAMES)}")
        for m in exp.methods:
            if m not in METHODS:
                raise ConfigError(f"unknown method {m!r}; valid: {', '.join(METHODS)}")
        for stage, section in exp.overrides.items():
            for key, value in section.items():
                if isinstance(value, dict) and (key not in exp.methods or stage not in PER_METHOD):
                    raise ConfigError(
                        f"[{stage}.{key}]: a per-method table belongs in "
                        f"{', '.join(f'[{s}.<method>]' for s in PER_METHOD)} and names one of "
                        f"this experiment's methods: {', '.join(exp.methods)}"
                    )
        if not exp.envs or not exp.methods:
            raise ConfigError("an experiment names at least one env and one method")
        return exp


@dataclass
class Node:
    """One artifact of the plan: its stage, config and input nodes (by slot)."""

    stage: str
    cfg: Any
    inputs: dict[str, Node]
    label: str
    id: str = ""

    def __post_init__(self) -> None:
        params, _ = split_params(self.cfg)
        version = stages.load(self.stage).version
        self.id = artifact_id(
            self.stage, version, params, {s: n.id for s, n in self.inputs.items()}
        )


@dataclass
class Plan:
    experiment: Experiment
    nodes: list[Node]  # topological order
    compares: dict[str, Node]  # env -> compare node

    def status(self, store: Store) -> dict[str, bool]:
        """Node id -> already in the store."""
        return {n.id: store.find(n.stage, n.id) is not None for n in self.nodes}


def expand(exp: Experiment) -> Plan:
    """Expand an experiment into its (deduplicated) graph of stage nodes."""
    nodes: dict[str, Node] = {}

    def add(
        stage: str,
        label: str,
        inputs: Mapping[str, Node] | None = None,
        env: str | None = None,
        method: str | None = None,
        **params: Any,
    ) -> Node:
        s = stages.load(stage)
        table = exp.overrides.get(stage, {})
        section = {k: v for k, v in table.items() if not isinstance(v, dict)}
        section |= table.get(method, {}) if method else {}
        cfg = s.make_config(exp.preset, env=env, **{**section, **params})
        if stage == "collect":  # the plan shows what a dataset costs
            h, w = cfg.size
            label = f"{label}: {cfg.n} samples x {cfg.views} views at {h}x{w}"
        node = Node(stage, cfg, dict(inputs or {}), label)
        return nodes.setdefault(node.id, node)

    compares: dict[str, Node] = {}
    for env in exp.envs:
        learned = [m for m in exp.methods if METHODS[m].state is None]
        states = [m for m in exp.methods if METHODS[m].state is not None]
        single = "pose" in states or bool(exp.overrides.get("collect", {}).get("single_shape"))
        runs: list[Node] = []
        if learned:
            data = add("collect", env, env=env, perturbed_views="multi-curl" in learned or None)
            views, res = data.cfg.views, data.cfg.res
            for m in learned:
                encoder, decoder = METHODS[m].encoder, METHODS[m].decoder
                # env: the preset's per-env entries, as `nerfrl pretrain` applies them
                pre = add("pretrain", f"{env} {m}", {"data": data}, env=env, method=m,
                          encoder=encoder, decoder=decoder)  # fmt: skip
                for ckpt in exp.checkpoints:
                    frz = add("freeze", f"{env} {m} @{ckpt}", {"pretrain": pre}, method=m,
                              checkpoint=ckpt)  # fmt: skip
                    if "render" in exp.overrides and str(decoder).endswith("-nerf"):
                        add("render", f"{env} {m} @{ckpt} render", {"pretrain": pre}, method=m,
                            checkpoint=ckpt)  # fmt: skip
                    for seed in exp.seeds:
                        runs.append(
                            add(
                                "ppo",
                                f"{env} {m} @{ckpt} seed {seed}",
                                {"encoder": frz},
                                env=env,
                                method=m,
                                seed=seed,
                                views=views,
                                res=res,
                                single_shape=data.cfg.single_shape,
                            )
                        )
        for m in states:
            for seed in exp.seeds:
                runs.append(
                    add(
                        "ppo",
                        f"{env} {m} seed {seed}",
                        env=env,
                        method=m,
                        state=METHODS[m].state,
                        seed=seed,
                        single_shape=single or m == "pose" or None,
                    )
                )
        for run in list(runs):
            for mp in exp.mask_perturb:
                if run.cfg.state is None or mp == "none":
                    add("eval", f"{run.label} mask {mp}", {"policy": run}, mask_perturb=mp)
        compares[env] = add(
            "compare",
            f"{env} compare",
            {f"runs.{i}": r for i, r in enumerate(sorted(runs, key=lambda r: r.id))},
        )
    return Plan(exp, list(nodes.values()), compares)


# ---- execution ----------------------------------------------------------------------------------
def run_node(
    store_root: str,
    stage: str,
    params: dict[str, Any],
    runtime: dict[str, Any],
    input_ids: dict[str, str],
) -> str:
    """Build one node from plain data (so a worker process or a Ray task can run it)."""
    store = Store(Path(store_root))
    s = stages.load(stage)
    cfg = s.config(**params, **runtime)
    inputs = {slot: store.get(id) for slot, id in input_ids.items()}
    return s.run(store, cfg, inputs).artifact.id


def _payload(node: Node, store: Store) -> tuple[str, str, dict, dict, dict]:
    params, runtime = split_params(node.cfg)
    return str(store.root), node.stage, params, runtime, {s: n.id for s, n in node.inputs.items()}


def _run_subprocess(store_root: str, stage: str, params: dict, runtime: dict, inputs: dict) -> str:
    """One node in a fresh interpreter: stages may start pools of their own."""
    payload = json.dumps([store_root, stage, params, runtime, inputs])
    proc = subprocess.run(
        [sys.executable, "-m", "nerfrl.experiment", payload], capture_output=True, text=True
    )
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"{stage} failed: {tail[0]}")
    return proc.stdout.strip().splitlines()[-1]


def execute(
    plan: Plan,
    store: Store,
    jobs: int = 1,
    executor: str = "local",
    address: str | None = None,
    on_done: Callable[[Node, bool], None] | None = None,
) -> None:
    """Run every node the store lacks, parents before children."""
    todo = [n for n in plan.nodes if store.find(n.stage, n.id) is None]
    for n in plan.nodes:
        if n not in todo and on_done:
            on_done(n, True)
    if executor == "ray":
        _execute_ray(todo, store, address, on_done)
    elif executor == "local":
        _execute_local(todo, store, jobs, on_done)
    else:
        raise ConfigError(f"unknown executor {executor!r}; valid: local, ray")


def _execute_local(
    todo: list[Node], store: Store, jobs: int, on_done: Callable[[Node, bool], None] | None
) -> None:
    if jobs <= 1:
        for n in todo:
            run_node(*_payload(n, store))
            if on_done:
                on_done(n, False)
        return
    pending = {n.id: n for n in todo}
    running: dict[Future[str], Node] = {}
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        while pending or running:
            busy = {n.id for n in running.values()}
            ready = [
                n
                for n in pending.values()
                if all(p.id not in pending and p.id not in busy for p in n.inputs.values())
            ]
            for n in ready[: jobs - len(running)]:
                del pending[n.id]
                running[pool.submit(_run_subprocess, *_payload(n, store))] = n
            if not running:
                raise RuntimeError("plan has a cycle")  # cannot happen: nodes are topological
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                n = running.pop(fut)
                fut.result()
                if on_done:
                    on_done(n, False)


def _execute_ray(
    todo: list[Node],
    store: Store,
    address: str | None,
    on_done: Callable[[Node, bool], None] | None,
) -> None:
    """Each node is a Ray task; Ray orders them through the object refs of their inputs."""
    try:
        import ray
    except ImportError as e:
        raise ConfigError("--executor ray needs Ray: pip install -e '.[ray]'") from e
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(num_cpus=1)(_ray_node)
    refs: dict[str, Any] = {}
    for n in todo:
        deps = [refs[p.id] for p in n.inputs.values() if p.id in refs]
        refs[n.id] = task.remote(_payload(n, store), *deps)
    by_ref = {refs[n.id]: n for n in todo}
    remaining = list(by_ref)
    while remaining:
        done, remaining = ray.wait(remaining, num_returns=1)
        ray.get(done[0])
        if on_done:
            on_done(by_ref[done[0]], False)


def _ray_node(payload: tuple, *deps: str) -> str:
    """A Ray task body; ``deps`` are the parents' results, passed only to order the tasks."""
    return run_node(*payload)


def _built(plan: Plan, store: Store, stage: str) -> Iterator[tuple[Node, Artifact, dict]]:
    """(node, artifact, its metrics) for each of the plan's `stage` nodes the store holds."""
    for n in plan.nodes:
        if n.stage == stage and (a := store.find(stage, n.id)) is not None:
            yield n, a, a.manifest.get("metrics", {})


def summary_rows(plan: Plan, store: Store) -> list[dict[str, Any]]:
    """Per env and method: mean final success over the seeds of the built ppo runs."""
    groups: dict[tuple[str, str], list[float]] = {}
    for n, _, metrics in _built(plan, store, "ppo"):
        label = n.label.rsplit(" seed ", 1)[0]
        env, method = label.split(" ", 1)
        groups.setdefault((env, method), []).append(float(metrics.get("final_success", 0.0)))
    return [
        {"env": e, "method": m, "seeds": len(v), "final_success": sum(v) / len(v)}
        for (e, m), v in sorted(groups.items())
    ]


def encoder_rows(plan: Plan, store: Store) -> list[dict[str, Any]]:
    """Per built pretrain node: its last representation report's headline and its figures."""
    rows = []
    for n, a, m in _built(plan, store, "pretrain"):
        grids = sorted((a.path / "grids").glob("*.png"))
        rows.append({
            "encoder": n.label, "minutes": m.get("train_minutes", float("nan")),
            "psnr_gain": m.get("psnr_region_gain", float("nan")),
            "untrained_psnr_gain": m.get("untrained_psnr_region_gain", float("nan")),
            "mlp_r2": m.get("mlp_r2_mean", float("nan")),
            "untrained_mlp_r2": m.get("untrained_mlp_r2_mean", float("nan")),
            "figures": [p for p in (a.path / "quality.png", *grids[-1:]) if p.exists()],
        })  # fmt: skip
    return rows


def geometry_rows(plan: Plan, store: Store) -> list[dict[str, Any]]:
    """Per built render node with --geometry: its checkpoint's epoch and per-object accuracy."""
    return [{"render": n.label, "epoch": m["epoch"],
             **{k: m[k] for k in m if k.startswith(("iou_", "chamfer_mm_"))}}
            for n, _, m in _built(plan, store, "render") if "iou_mean" in m]  # fmt: skip


def _main(argv: list[str]) -> int:
    store_root, stage, params, runtime, inputs = json.loads(argv[0])
    print(run_node(store_root, stage, params, runtime, inputs))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
