"""An experiment file becomes a graph of nodes: one per artifact, its id known before it runs."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from nerfrl import stages
from nerfrl.experiment.spec import Experiment
from nerfrl.names import METHODS, RECONSTRUCTING, RENDERABLE
from nerfrl.stages import ConfigError, split_params
from nerfrl.stages.ppo import observation_of
from nerfrl.store import Store, artifact_id


@dataclass
class Node:
    """One artifact of the plan: its stage, config and input nodes (by slot), and the env,
    method and seed it belongs to where it belongs to one."""

    stage: str
    cfg: Any
    inputs: dict[str, Node]
    label: str
    sources: dict[str, str] = field(default_factory=dict, compare=False)
    env: str = ""
    method: str = ""
    seed: int | None = None
    curve: bool = False
    """An eval node of `curve_shapes`: one point of a learning curve, not a table's cell."""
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


def load_plan(path: Path, only: str | None = None) -> Plan:
    """The plan of an experiment file; any bad value is one ConfigError naming the file.
    `only` (comma-separated methods of the file) keeps those rows: a study too long for one
    sitting runs a few rows at a time, each set with a compare (and curve file) of its own."""
    exp = Experiment.load(path)
    if only is not None:
        keep = [m.strip() for m in only.split(",")]
        bad = [m for m in keep if m not in exp.methods]
        if bad or not keep:
            raise ConfigError(
                f"--only {only!r}: {', '.join(bad) or 'no method'} is not a method of {path}; "
                f"valid: comma-separated, of {', '.join(exp.methods)}"
            )
        exp = replace(exp, methods=tuple(m for m in exp.methods if m in keep))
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
        seed_of: int | None = None,
        curve: bool = False,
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
        node = Node(
            stage,
            cfg,
            dict(inputs or {}),
            label,
            resolved.sources,
            env or "",
            method or "",
            seed_of,
            curve,
        )
        return nodes.setdefault(node.id, node)

    compares: dict[str, Node] = {}
    for env in exp.envs:
        learned = [m for m in exp.methods if METHODS[m].state is None]
        states = [m for m in exp.methods if METHODS[m].state is not None]
        # state runs are single-shape where the data is, pose always; else as [ppo.<method>] says
        single = bool(exp.overrides.get("collect", {}).get("single_shape"))
        runs: list[Node] = []
        probe = None
        if learned and exp.probe_data:
            probe = add("collect", f"{env} probe data", env=env, **exp.probe_data)
        for m in learned:
            method = METHODS[m]
            # Multi-CURL's pairs are perturbed views: a dataset of its own, the others share one
            perturbed = m == "multi-curl"
            data = add(
                "collect",
                f"{env} perturbed" if perturbed else env,
                env=env,
                perturbed_views=perturbed or None,
            )
            observed = observation_of(split_params(data.cfg)[0])
            # env: the preset's per-env entries, as `nerfrl pretrain` applies them
            pre = add(
                "pretrain",
                f"{env} {m}",
                {"data": data},
                env=env,
                method=m,
                encoder=method.encoder,
                decoder=method.decoder,
                epochs=0 if method.untrained else None,
            )
            for ckpt in exp.checkpoints if not method.untrained else ("best",):
                frozen_inputs = {"pretrain": pre} | ({"probe": probe} if probe else {})
                frz = add(
                    "freeze",
                    f"{env} {m} @{ckpt}",
                    frozen_inputs,
                    env=env,
                    method=m,
                    checkpoint=ckpt,
                )
                _renders(add, exp, pre, probe, env, m, ckpt)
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
                            seed_of=seed,
                        )
                    )
        for m in states:
            seeds = exp.seeds if m != "random" else exp.seeds[:1]  # no learning: one curve
            for seed in seeds:
                runs.append(
                    add(
                        "ppo",
                        f"{env} {m} seed {seed}",
                        env=env,
                        method=m,
                        state=METHODS[m].state,
                        seed=seed,
                        single_shape=single or m == "pose" or None,
                        seed_of=seed,
                    )
                )
        for run in list(runs):
            _evals(add, exp, run, env)
        compares[env] = add(
            "compare",
            f"{env} compare",
            {f"runs.{i}": r for i, r in enumerate(sorted(runs, key=lambda r: r.id))},
            env=env,
        )
    return Plan(exp, list(nodes.values()), compares)


def _renders(
    add: Any, exp: Experiment, pre: Node, probe: Node | None, env: str, m: str, ckpt: str
) -> None:
    """With a [render] table, the render nodes of one pretrain checkpoint: its own data for a
    decoder with a 3D field; with [render] report, every decoder that draws images, and on the
    probe dataset too where there is one (the report on data the encoder never saw)."""
    table = exp.overrides.get("render")
    decoder = METHODS[m].decoder
    if table is None or decoder not in (RECONSTRUCTING if table.get("report") else RENDERABLE):
        return
    flat = {} if decoder in RENDERABLE else {"orbit": False, "mesh": False, "geometry": 0}
    on = {"": {"pretrain": pre}} | (
        {" probe data": {"pretrain": pre, "data": probe}} if probe and table.get("report") else {}
    )
    for tag, inputs in on.items():
        add(
            "render",
            f"{env} {m} @{ckpt} render{tag}",
            inputs,
            env=env,
            method=m,
            checkpoint=ckpt,
            **flat,
        )


def checkpoint_steps(cfg: Any) -> list[str]:
    """The checkpoints a ppo config saves, as eval's `checkpoint` names them: every
    checkpoint_every steps (the first step at or past each, counted in steps of n_envs) before
    `steps`, then "last" (the end of the last rollout)."""
    every, n = cfg.checkpoint_every, cfg.n_envs
    return [str(-(-k // n) * n) for k in range(every, cfg.steps, every)] + ["last"]


def _evals(add: Any, exp: Experiment, run: Node, env: str) -> None:
    """The eval nodes of one ppo run: its best checkpoint at each mask perturbation level of
    `mask_perturb` and on each shape split of `eval_shapes` (their product), then each of its
    checkpoints on each split of `curve_shapes`; state policies see no masks, random actions
    have no policy, a single-shape run has no splits."""
    if run.cfg.state == "random" or not (exp.mask_perturb or exp.eval_shapes or exp.curve_shapes):
        return
    single = run.cfg.single_shape or run.cfg.state == "pose"
    if single and set(exp.eval_shapes + exp.curve_shapes) - {"all"}:
        raise ConfigError(
            f"eval_shapes, curve_shapes: {run.label} is a single-shape run, which has no shape "
            "splits; valid there: all"
        )
    points: list[tuple[str, dict[str, Any]]] = []  # (label tags, eval params)
    tabled = exp.mask_perturb or exp.eval_shapes
    for mp in (exp.mask_perturb or ("none",)) if tabled else ():
        if run.cfg.state is not None and mp != "none":
            continue
        for split in exp.eval_shapes or ("all",):
            tags = (f" mask {mp}" if exp.mask_perturb else "") + (
                f" shapes {split}" if exp.eval_shapes else ""
            )
            points.append((tags, {"mask_perturb": mp, "shapes": split}))
    for split in exp.curve_shapes:
        for ckpt in checkpoint_steps(run.cfg):
            params = {"curve": True, "checkpoint": ckpt, "shapes": split, "video": 0}
            points.append((f" @{ckpt} shapes {split}", params))
    for tags, params in points:
        add(
            "eval",
            f"{run.label}{tags}",
            {"policy": run},
            env=env,
            method=run.method,
            seed_of=run.seed,
            **params,
        )
