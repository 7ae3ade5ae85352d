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
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nerfrl import stages
from nerfrl.names import ENV_NAMES, METHODS
from nerfrl.stages import ConfigError, split_params, typed
from nerfrl.stages.ppo import observation_of
from nerfrl.store import Artifact, Store, artifact_id

STAGE_SECTIONS = ("collect", "pretrain", "freeze", "render", "ppo", "eval")
TOP_KEYS: dict[str, Any] = {
    "name": str,
    "envs": tuple[str, ...],
    "methods": tuple[str, ...],
    "seeds": tuple[int, ...],
    "preset": str,
    "checkpoints": tuple[str | int, ...],
    "mask_perturb": tuple[str, ...],
    "note": str,
}
"""The experiment file's top-level keys and the type of each."""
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
    note: str = ""
    """Printed under the results (the demo: where the full study's numbers are)."""

    @classmethod
    def load(cls, path: Path) -> Experiment:
        try:
            raw = tomllib.loads(Path(path).read_text())
        except OSError as e:
            raise ConfigError(f"cannot read experiment file {path}: {e.strerror}") from e
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"experiment file {path} is not valid TOML: {e}") from e
        try:
            return cls.from_dict(raw, default_name=Path(path).stem)
        except ConfigError as e:
            raise ConfigError(f"experiment file {path}: {e}") from e

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], default_name: str = "experiment") -> Experiment:
        unknown = set(raw) - set(TOP_KEYS) - set(STAGE_SECTIONS)
        if unknown:
            raise ConfigError(
                f"unknown key {sorted(unknown)[0]!r}; valid: "
                f"{', '.join(sorted(set(TOP_KEYS) | set(STAGE_SECTIONS)))}"
            )
        top = {k: typed(k, raw[k], TOP_KEYS[k]) for k in TOP_KEYS if k in raw}
        for k in STAGE_SECTIONS:
            if k in raw and not isinstance(raw[k], Mapping):
                raise ConfigError(f"{k} = {raw[k]!r} is not a table; write it as [{k}]")
        exp = cls(
            name=top.get("name", default_name),
            envs=top.get("envs", ()),
            methods=top.get("methods", ()),
            seeds=top.get("seeds", (0,)),
            preset=top.get("preset", "tiny"),
            checkpoints=tuple(str(c) for c in top.get("checkpoints", ("best",))),
            mask_perturb=top.get("mask_perturb", ()),
            note=top.get("note", ""),
            overrides={k: dict(raw[k]) for k in STAGE_SECTIONS if k in raw},
        )
        for env in exp.envs:
            if env not in ENV_NAMES:
                raise ConfigError(f"envs: unknown env {env!r}; valid: {', '.join(ENV_NAMES)}")
        for m in exp.methods:
            if m not in METHODS:
                raise ConfigError(f"methods: unknown method {m!r}; valid: {', '.join(METHODS)}")
        presets = stages.load(STAGE_SECTIONS[0]).presets  # every stage has the same names
        if exp.preset not in presets:
            raise ConfigError(f"preset: unknown preset {exp.preset!r}; valid: {', '.join(presets)}")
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
    sources: dict[str, str] = field(default_factory=dict, compare=False)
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


def load_plan(path: Path) -> Plan:
    """The plan of an experiment file; any bad value is one ConfigError naming the file."""
    exp = Experiment.load(path)
    try:
        return expand(exp)
    except ConfigError as e:
        raise ConfigError(f"experiment file {path}: {e}") from e


def expand(exp: Experiment) -> Plan:
    """Expand an experiment into its (deduplicated) graph of stage nodes."""
    nodes: dict[str, Node] = {}

    def add(
        stage: str,
        label: str,
        inputs: Mapping[str, Node] | None = None,
        env: str | None = None,
        method: str | None = None,
        derived: Mapping[str, Any] | None = None,
        **params: Any,
    ) -> Node:
        s = stages.load(stage)
        table = exp.overrides.get(stage, {})
        layers = [(f"file [{stage}]", {k: v for k, v in table.items() if not isinstance(v, dict)})]
        if method and method in table:
            layers.append((f"file [{stage}.{method}]", table[method]))
        resolved = s.resolve(
            exp.preset, env, [*layers, ("encoder's data", derived or {}), ("plan", params)]
        )
        cfg = resolved.cfg
        if stage == "collect":  # the plan shows what a dataset costs
            h, w = cfg.size
            label = f"{label}: {cfg.n} samples x {cfg.views} views at {h}x{w}"
        node = Node(stage, cfg, dict(inputs or {}), label, resolved.sources)
        return nodes.setdefault(node.id, node)

    compares: dict[str, Node] = {}
    for env in exp.envs:
        learned = [m for m in exp.methods if METHODS[m].state is None]
        states = [m for m in exp.methods if METHODS[m].state is not None]
        single = "pose" in states or bool(exp.overrides.get("collect", {}).get("single_shape"))
        runs: list[Node] = []
        if learned:
            data = add("collect", env, env=env, perturbed_views="multi-curl" in learned or None)
            observed = observation_of(split_params(data.cfg)[0])
            for m in learned:
                encoder, decoder = METHODS[m].encoder, METHODS[m].decoder
                # env: the preset's per-env entries, as `nerfrl pretrain` applies them
                pre = add(
                    "pretrain",
                    f"{env} {m}",
                    {"data": data},
                    env=env,
                    method=m,
                    encoder=encoder,
                    decoder=decoder,
                )
                for ckpt in exp.checkpoints:
                    frz = add(
                        "freeze", f"{env} {m} @{ckpt}", {"pretrain": pre}, method=m, checkpoint=ckpt
                    )
                    if "render" in exp.overrides and str(decoder).endswith("-nerf"):
                        add(
                            "render",
                            f"{env} {m} @{ckpt} render",
                            {"pretrain": pre},
                            method=m,
                            checkpoint=ckpt,
                        )
                    for seed in exp.seeds:
                        runs.append(
                            add(
                                "ppo",
                                f"{env} {m} @{ckpt} seed {seed}",
                                {"encoder": frz},
                                env=env,
                                method=m,
                                seed=seed,
                                derived=observed,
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


@dataclass
class Job:
    """A node running in a worker process: when it started and the last line it printed."""

    node: Node
    started: float = field(default_factory=time.monotonic)
    last: str = ""

    @property
    def minutes(self) -> float:
        return (time.monotonic() - self.started) / 60


def _run_subprocess(
    job: Job, store_root: str, stage: str, params: dict, runtime: dict, inputs: dict
) -> str:
    """One node in a fresh interpreter (stages may start pools of their own); its stderr lines
    (progress, reports) are kept in `job.last` for the plan's status lines."""
    payload = json.dumps([store_root, stage, params, runtime, inputs])
    proc = subprocess.Popen(
        [sys.executable, "-m", "nerfrl.experiment", payload],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None and proc.stdout is not None
    for line in proc.stderr:
        if line.strip():
            job.last = line.strip()
    stdout = proc.stdout.read()
    if proc.wait() != 0:
        raise RuntimeError(f"{stage} {job.node.label} failed: {job.last or '(no output)'}")
    return stdout.strip().splitlines()[-1]


StatusFn = Callable[[list[Job]], None]


def execute(
    plan: Plan,
    store: Store,
    jobs: int = 1,
    executor: str = "local",
    address: str | None = None,
    on_done: Callable[[Node, bool], None] | None = None,
    on_status: StatusFn | None = None,
) -> None:
    """Run every node the store lacks, parents before children. With jobs > 1, `on_status`
    gets the running jobs every STATUS_SECONDS and whenever one starts or ends."""
    todo = [n for n in plan.nodes if store.find(n.stage, n.id) is None]
    for n in plan.nodes:
        if n not in todo and on_done:
            on_done(n, True)
    if executor == "ray":
        _execute_ray(todo, store, address, on_done)
    elif executor == "local":
        _execute_local(todo, store, jobs, on_done, on_status)
    else:
        raise ConfigError(f"unknown executor {executor!r}; valid: local, ray")


STATUS_SECONDS = 20.0


def _execute_local(
    todo: list[Node],
    store: Store,
    jobs: int,
    on_done: Callable[[Node, bool], None] | None,
    on_status: StatusFn | None = None,
) -> None:
    if jobs <= 1:
        for n in todo:
            run_node(*_payload(n, store))
            if on_done:
                on_done(n, False)
        return
    pending = {n.id: n for n in todo}
    running: dict[Future[str], Job] = {}
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        while pending or running:
            busy = {j.node.id for j in running.values()}
            ready = [
                n
                for n in pending.values()
                if all(p.id not in pending and p.id not in busy for p in n.inputs.values())
            ]
            for n in ready[: jobs - len(running)]:
                del pending[n.id]
                job = Job(n)
                running[pool.submit(_run_subprocess, job, *_payload(n, store))] = job
            if not running:
                raise RuntimeError("plan has a cycle")  # cannot happen: nodes are topological
            if on_status:
                on_status(list(running.values()))
            finished, _ = wait(running, timeout=STATUS_SECONDS, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = running.pop(fut)
                fut.result()
                if on_done:
                    on_done(job.node, False)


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
    """Per env and method: mean final success over the seeds of the built ppo runs, and the
    step they ran to (the fewest of its seeds)."""
    groups: dict[tuple[str, str], list[tuple[float, int]]] = {}
    for n, _, metrics in _built(plan, store, "ppo"):
        label = n.label.rsplit(" seed ", 1)[0]
        env, method = label.split(" ", 1)
        groups.setdefault((env, method), []).append(
            (float(metrics.get("final_success", 0.0)), int(metrics.get("steps", n.cfg.steps)))
        )
    return [
        {
            "env": e,
            "method": m,
            "seeds": len(v),
            "steps": min(st for _, st in v),
            "final_success": sum(x for x, _ in v) / len(v),
        }
        for (e, m), v in sorted(groups.items())
    ]


def plan_table(plan: Plan, store: Store) -> Any:
    """The plan as a rich table: each node's stage, id, what it is, reused or to run."""
    from rich.table import Table

    done = plan.status(store)
    table = Table(
        title=f"plan {plan.experiment.name}: {len(plan.nodes)} artifacts, "
        f"{sum(not v for v in done.values())} to run"
    )
    for col in ("stage", "id", "what", "status"):
        table.add_column(col)
    for n in plan.nodes:
        table.add_row(
            n.stage,
            n.id[:12],
            n.label,
            "[green]reused[/green]" if done[n.id] else "[yellow]to run[/yellow]",
        )
    return table


def result_tables(plan: Plan, store: Store) -> list[Any]:
    """What a finished plan shows: final success per method (and the step it is measured at),
    what each encoder learned, the geometry of rendered surfaces, the compare plots, the note."""
    from rich.table import Table

    name = plan.experiment.name
    summary = Table(title=f"{name}: final success (mean over seeds)")
    for col in ("env", "method", "seeds", "at step", "final success"):
        summary.add_column(col)
    for row in summary_rows(plan, store):
        summary.add_row(
            row["env"],
            row["method"],
            str(row["seeds"]),
            f"{row['steps']:,}",
            f"{row['final_success']:.2f}",
        )
    shown: list[Any] = [summary]
    encoders = encoder_rows(plan, store)
    if encoders:
        learned = Table(title=f"{name}: what the encoders learned (held-out episodes)")
        for col in (
            "encoder",
            "steps",
            "PSNR - mean image (untrained)",
            "MLP probe R^2 (untrained)",
        ):
            learned.add_column(col)
        for r in encoders:
            learned.add_row(
                r["encoder"],
                str(r["steps"]),
                f"{r['psnr_gain']:+.1f} dB ({r['untrained_psnr_gain']:+.1f})",
                f"{r['mlp_r2']:.2f} ({r['untrained_mlp_r2']:.2f})",
            )
        shown.append(learned)
        shown += [f"{r['encoder']}: " + ", ".join(str(p) for p in r["figures"]) for r in encoders]
    geometry = geometry_rows(plan, store)
    if geometry:
        objects = sorted(k[4:] for k in geometry[0] if k.startswith("iou_") and k != "iou_mean")
        shapes = Table(title=f"{name}: geometry of the extracted surfaces (held-out samples)")
        for col in ("encoder", "epoch", *(f"IoU {o}" for o in objects), "Chamfer mean (mm)"):
            shapes.add_column(col)
        for r in geometry:
            shapes.add_row(
                r["render"].removesuffix(" render"),
                str(r["epoch"]),
                *(f"{r[f'iou_{o}']:.2f}" for o in objects),
                f"{r['chamfer_mm_mean']:.1f}",
            )
        shown.append(shapes)
    for env, node in plan.compares.items():
        a = store.find("compare", node.id)
        plots = sorted(a.path.glob("*.png")) if a else []
        shown.append(f"{env}: {plots[0] if plots else a.path if a else '(not built)'}")
    if plan.experiment.note:
        shown.append(plan.experiment.note)
    return shown


def encoder_rows(plan: Plan, store: Store) -> list[dict[str, Any]]:
    """Per built pretrain node: its last representation report's headline and its figures."""
    rows = []
    for n, a, m in _built(plan, store, "pretrain"):
        grids = sorted((a.path / "grids").glob("*.png"))
        rows.append(
            {
                "encoder": n.label,
                "steps": m.get("steps", 0),
                "psnr_gain": m.get("psnr_region_gain", float("nan")),
                "untrained_psnr_gain": m.get("untrained_psnr_region_gain", float("nan")),
                "mlp_r2": m.get("mlp_r2_mean", float("nan")),
                "untrained_mlp_r2": m.get("untrained_mlp_r2_mean", float("nan")),
                "figures": [p for p in (a.path / "quality.png", *grids[-1:]) if p.exists()],
            }
        )
    return rows


def geometry_rows(plan: Plan, store: Store) -> list[dict[str, Any]]:
    """Per built render node with --geometry: its checkpoint's epoch and per-object accuracy."""
    return [
        {
            "render": n.label,
            "epoch": m["epoch"],
            **{k: m[k] for k in m if k.startswith(("iou_", "chamfer_mm_"))},
        }
        for n, _, m in _built(plan, store, "render")
        if "iou_mean" in m
    ]


def _main(argv: list[str]) -> int:
    store_root, stage, params, runtime, inputs = json.loads(argv[0])
    print(run_node(store_root, stage, params, runtime, inputs))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
