"""The ``nerfrl`` command line: parse, call a stage through the store, print.

Heavy libraries (torch, mujoco) are imported inside the stages, never here, so ``nerfrl --help``
and ``nerfrl ls`` answer at once.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from rich.tree import Tree

from nerfrl import stages
from nerfrl.errors import UserError, parse_res
from nerfrl.flags import with_config_flags
from nerfrl.stages import DEFAULT_PRESET, ConfigError, Stage
from nerfrl.store import RESUME_SUFFIX, Artifact, Store, StoreError, dir_size, open_store

app = typer.Typer(
    help="Reinforcement learning with NeRF-supervised state representations.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


@dataclass
class State:
    store: Path | None = None
    """--store as given (None: $NERFRL_STORE or ./artifacts, see nerfrl.store.open_store)."""
    debug: bool = False
    quiet: bool = False


state = State()


@app.callback()
def _global(
    store: Annotated[
        Path | None,
        typer.Option(help="Artifact store root [default: $NERFRL_STORE or ./artifacts]"),
    ] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print only results.")] = False,
) -> None:
    state.store = store
    state.debug = debug
    state.quiet = quiet


def _store(writable: bool = False) -> Store:
    return open_store(state.store, writable=writable)


def _say(msg: str) -> None:
    if not state.quiet:
        err.print(msg)


# ---- running stages -------------------------------------------------------------------------
def _resolve_input(
    store: Store, slot: str, upstream: str, ref: str | None, env: str | None = None
) -> Artifact:
    """An explicit id, else the newest complete upstream artifact (of ``env`` if given)."""
    if ref is not None:
        a = store.get(ref)
        if a.stage != upstream:
            raise StoreError(f"--{slot} {ref} is a {a.stage} artifact; expected a {upstream} one")
        return a
    a = store.newest(upstream, (lambda a: a.manifest.get("env") == env) if env else None)
    if a is None:
        where = f" for env {env!r}" if env else ""
        raise StoreError(f"no {upstream} artifact{where} in {store.root}: run `nerfrl {upstream}`")
    _say(f"using {upstream} {a.short} (newest{' for ' + env if env else ''}) as --{slot}")
    return a


def _run(stage: Stage, cfg: Any, inputs: dict[str, Artifact], as_json: bool) -> Artifact:
    store = _store(writable=True)
    result = stage.run(store, cfg, inputs)
    a = result.artifact
    m = a.manifest
    if result.reused:
        _say(f"reused {a.id} (computed {m['created']}, took {m['wall_time_s']:.1f} s)")
    else:
        _say(f"built {stage.name} {a.id} in {m['wall_time_s']:.1f} s")
        if m.get("metrics"):
            _say("  " + ", ".join(f"{k}={_fmt(v)}" for k, v in m["metrics"].items()))
    if as_json:
        out.print_json(json.dumps(m))
    else:
        print(a.id)
    return a


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


JsonOpt = Annotated[bool, typer.Option("--json", help="Print the manifest instead of the id.")]
PRESET_HELP = "{stage} preset: tiny (minutes), cpu (learns on a 2-core CPU) or paper."


def stage_config(name: str) -> type:
    """The Config dataclass of a stage (its fields become the command's flags)."""
    return stages.load(name).config


DeviceOpt = Annotated[str, typer.Option(help="auto, cpu or cuda.")]
ShowOpt = Annotated[
    bool,
    typer.Option("--show-config", help="Print the resolved config, each value's source, and exit."),
]


def _config(
    stage: Stage,
    preset: str | None,
    env: str | None,
    flags: dict[str, Any],
    derived: dict[str, Any] | None = None,
    show: bool = False,
) -> Any:
    """The stage's config: defaults < preset < preset's env entry < `derived` < flags. With
    `show`, print each field's value and source and stop (nothing runs, the store is unchanged)."""
    resolved = stage.resolve(preset, env, [("encoder's data", derived or {}), ("flag", flags)])
    if show:
        out.print(f"[bold]{stage.name}[/bold] config (preset {preset}, env {env}):")
        for line in resolved.lines():
            out.print("  " + line, markup=False)
        raise typer.Exit(0)
    return resolved.cfg


@app.command()
@with_config_flags(stage_config("collect"), skip=("env", "res"))
def collect(
    env: Annotated[str, typer.Argument(help="Environment: mug, push, door or door-parts.")],
    res: Annotated[
        str | None, typer.Option(help="Image side (64) or height x width (150x200).")
    ] = None,
    preset: Annotated[str, typer.Option(help=PRESET_HELP.format(stage="collect"))] = DEFAULT_PRESET,
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Render an offline multi-view dataset (images, masks, cameras) of ENV; every field of the
    collect config is a flag, `--preset` fills the rest."""
    stage = stages.load("collect")
    flags = {**overrides, "res": None if res is None else parse_res(res)}
    _run(stage, _config(stage, preset, env, flags, show=show_config), {}, as_json)


@app.command()
@with_config_flags(stage_config("pretrain"), skip=("device",))
def pretrain(
    data: Annotated[str | None, typer.Option(help="collect artifact id [default: newest].")] = None,
    env: Annotated[str | None, typer.Option(help="Pick the newest dataset of this env.")] = None,
    preset: Annotated[
        str, typer.Option(help="Parameter preset: tiny (minutes), cpu (learns on a CPU) or paper.")
    ] = DEFAULT_PRESET,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Train an encoder with a NeRF, convolutional or contrastive objective (every field of the
    pretrain config is a flag; `--preset` fills the rest)."""
    stage = stages.load("pretrain")
    store = _store()
    inputs = {"data": _resolve_input(store, "data", "collect", data, env)}
    cfg = _config(
        stage,
        preset,
        inputs["data"].manifest.get("env"),
        {**overrides, "device": device},
        show=show_config,
    )
    _run(stage, cfg, inputs, as_json)


@app.command()
@with_config_flags(stage_config("freeze"), skip=("device",))
def freeze(
    from_: Annotated[
        str | None, typer.Option("--from", help="pretrain artifact id [default: newest].")
    ] = None,
    env: Annotated[str | None, typer.Option(help="Pick the newest pretrain of this env.")] = None,
    probe_data: Annotated[
        str | None,
        typer.Option(help="collect artifact (another seed) the per-object probes also score."),
    ] = None,
    preset: Annotated[str, typer.Option(help=PRESET_HELP.format(stage="freeze"))] = DEFAULT_PRESET,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Freeze a trained encoder for RL (eval-mode weights + latent statistics + probes)."""
    stage = stages.load("freeze")
    cfg = _config(stage, preset, None, {**overrides, "device": device}, show=show_config)
    store = _store()
    inputs = {"pretrain": _resolve_input(store, "from", "pretrain", from_, env)}
    if probe_data is not None:
        inputs["probe"] = _resolve_input(store, "probe-data", "collect", probe_data)
    _run(stage, cfg, inputs, as_json)


@app.command()
@with_config_flags(stage_config("render"), skip=("device",))
def render(
    id: Annotated[str, typer.Argument(help="pretrain artifact id (a decoder that draws images).")],
    data: Annotated[
        str | None,
        typer.Option(help="collect artifact to render and report on [default: the pretrain's]."),
    ] = None,
    preset: Annotated[str, typer.Option(help=PRESET_HELP.format(stage="render"))] = DEFAULT_PRESET,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Render what a latent knows: input views, novel views, each object alone; with --report,
    the representation report on the dataset (one the encoder never saw: --data)."""
    stage = stages.load("render")
    cfg = _config(stage, preset, None, {**overrides, "device": device}, show=show_config)
    store = _store()
    inputs = {"pretrain": _resolve_input(store, "id", "pretrain", id)}
    if data is not None:
        inputs["data"] = _resolve_input(store, "data", "collect", data)
    a = _run(stage, cfg, inputs, as_json)
    _say(f"images in {a.path}")


@app.command()
@with_config_flags(
    stage_config("ppo"), skip=("device", "env", "state", "views", "res", "single_shape")
)
def ppo(
    encoder: Annotated[
        str | None,
        typer.Option(help="freeze or pretrain (frozen at its best) artifact id [default: newest]."),
    ] = None,
    state_kind: Annotated[
        str | None,
        typer.Option("--state", help="keypoints, pose or random instead of an encoder."),
    ] = None,
    env: Annotated[str | None, typer.Option(help="mug, push, door or door-parts.")] = None,
    single_shape: Annotated[
        bool, typer.Option(help="State runs: the single-shape env (encoder runs: from its data).")
    ] = False,
    preset: Annotated[
        str, typer.Option(help="Parameter preset: tiny (minutes), cpu (300k steps) or paper.")
    ] = DEFAULT_PRESET,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Train PPO on frozen latents (or on expert keypoints / pose state); every field of the
    ppo config is a flag, `--preset` fills the rest."""
    from nerfrl.stages.ppo import observation_of

    if single_shape and state_kind is None:
        raise ConfigError("--single-shape is for --state runs; an encoder run uses its data's")
    stage = stages.load("ppo")
    store = _store()
    inputs: dict[str, Artifact] = {}
    derived: dict[str, Any] = {}
    if state_kind is None:
        enc = _frozen_encoder(store, encoder, env, device, dry=show_config)
        inputs["encoder"] = enc
        upstream = store.lineage(enc)
        data = (upstream.get("pretrain.data") or upstream["data"]).manifest
        if env is not None and data.get("env") not in (None, env):
            raise ConfigError(f"encoder {enc.short} was trained on {data['env']}, not {env}")
        env = data.get("env", env)
        derived = observation_of(data["params"])
    elif encoder is not None:
        raise ConfigError("give either --encoder or --state, not both")
    flags = {
        **overrides,
        "state": state_kind,
        "device": device,
        "single_shape": True if single_shape else None,
    }
    _run(stage, _config(stage, preset, env, flags, derived, show_config), inputs, as_json)


def _frozen_encoder(
    store: Store, ref: str | None, env: str | None, device: str, dry: bool = False
) -> Artifact:
    """--encoder as a freeze artifact: a pretrain artifact (the given one, or the newest of
    either stage) is frozen at its best checkpoint first, through the store (so only once);
    `dry`: a pretrain artifact is returned as it is (its model.json holds the same spec)."""
    if ref is not None:
        a = store.get(ref)
        if a.stage not in ("freeze", "pretrain"):
            raise StoreError(
                f"--encoder {ref} is a {a.stage} artifact; expected a freeze or pretrain one"
            )
    else:
        where = (lambda a: a.manifest.get("env") == env) if env else None
        found = [x for x in (store.newest("freeze", where), store.newest("pretrain", where)) if x]
        if not found:
            raise StoreError(
                f"no freeze or pretrain artifact{f' for env {env!r}' if env else ''} "
                f"in {store.root}: run `nerfrl pretrain`"
            )
        a = max(found, key=lambda x: (x.path / "manifest.json").stat().st_mtime)
        _say(f"using {a.stage} {a.short} (newest{' for ' + env if env else ''}) as --encoder")
    if a.stage == "pretrain" and not dry:
        stage = stages.load("freeze")
        frozen = stage.run(store, stage.make_config(DEFAULT_PRESET, device=device), {"pretrain": a})
        _say(f"froze pretrain {a.short} at its best checkpoint: freeze {frozen.artifact.short}")
        a = frozen.artifact
    return a


@app.command("eval")
@with_config_flags(stage_config("eval"), skip=("device",))
def eval_(
    policy: Annotated[str | None, typer.Option(help="ppo artifact id [default: newest].")] = None,
    preset: Annotated[str, typer.Option(help=PRESET_HELP.format(stage="eval"))] = DEFAULT_PRESET,
    device: DeviceOpt = "auto",
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Evaluate a policy: success rate with a confidence interval, optional GIFs."""
    stage = stages.load("eval")
    cfg = _config(stage, preset, None, {**overrides, "device": device}, show=show_config)
    store = _store()
    inputs = {"policy": _resolve_input(store, "policy", "ppo", policy)}
    _run(stage, cfg, inputs, as_json)


@app.command()
@with_config_flags(stage_config("compare"))
def compare(
    ids: Annotated[
        list[str] | None, typer.Argument(help="ppo artifact ids [default: all].")
    ] = None,
    out_dir: Annotated[Path | None, typer.Option("--out", help="Also copy plots here.")] = None,
    preset: Annotated[str, typer.Option(help=PRESET_HELP.format(stage="compare"))] = DEFAULT_PRESET,
    as_json: JsonOpt = False,
    show_config: ShowOpt = False,
    **overrides: Any,
) -> None:
    """Learning curves of several ppo runs grouped by method, with IQM tables."""
    stage = stages.load("compare")
    cfg = _config(stage, preset, None, overrides, show=show_config)
    store = _store()
    runs = [store.get(i) for i in ids] if ids else store.artifacts("ppo")
    if not runs:
        raise StoreError("no ppo artifacts to compare: run `nerfrl ppo` first")
    bad = [a for a in runs if a.stage != "ppo"]
    if bad:
        raise StoreError(f"{bad[0].short} is a {bad[0].stage} artifact; compare takes ppo runs")
    runs = sorted(set(runs), key=lambda a: a.id)
    a = _run(stage, cfg, {f"runs.{i}": r for i, r in enumerate(runs)}, as_json)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        for f in a.path.iterdir():
            if f.suffix in {".png", ".svg", ".pdf", ".csv", ".md"}:
                shutil.copy2(f, out_dir / f.name)
        _say(f"plots copied to {out_dir}")


OnlyOpt = Annotated[
    str | None,
    typer.Option(
        help="Only these methods of the file, comma-separated (a compare and curve file of "
        "their own)."
    ),
]


@app.command("run")
def run_experiment(
    file: Annotated[Path, typer.Argument(help="Experiment file (experiments/*.toml).")],
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Show the plan and each node's config; run nothing.")
    ] = False,
    jobs: Annotated[int, typer.Option(help="Independent artifacts run in parallel.")] = 1,
    pin: Annotated[
        bool, typer.Option("--pin", help="Each job on a core of its own, one torch thread.")
    ] = False,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Publish the study here [default: the file's [publish] out]."),
    ] = None,
    executor: Annotated[str, typer.Option(help="local or ray.")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address.")] = None,
    only: OnlyOpt = None,
    estimate: Annotated[
        bool | None,
        typer.Option(
            "--estimate/--no-estimate",
            help="Time this machine for a few seconds and print the expected duration "
            "(by default before a run, not with --dry-run).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Run an experiment file: plan the stage graph, compute only what the store lacks, then
    publish its curve file, figures and tables where the file's [publish] table says."""
    import time

    from nerfrl import experiment

    if executor not in ("local", "ray"):
        raise ConfigError(f"unknown executor {executor!r}; valid: local, ray")
    if jobs < 1:
        raise ConfigError(f"--jobs {jobs} is invalid; valid: 1 or more")
    if pin and executor != "local":
        raise ConfigError("--pin is for --executor local (Ray places its own tasks)")
    plan = experiment.load_plan(file, only)
    if pin:
        experiment.cores_for(jobs)  # enough cores, before anything runs
    store = _store(writable=not dry_run)
    err.print(experiment.plan_table(plan, store))
    before = plan.status(store)
    expected = None
    wanted = not dry_run if estimate is None else estimate
    if wanted and executor == "local" and not state.quiet and not all(before.values()):
        e = experiment.estimate(plan, store, jobs, pin)
        expected = e.seconds
        _say(
            f"expected: about {_minutes(e.seconds)} on this machine's "
            f"{len(os.sched_getaffinity(0))} cores with --jobs {jobs}{' --pin' * pin} "
            f"(fp32 matmul {e.gflops:.0f} GFLOP/s; timed in {e.spent:.0f} s"
            + (f"; {e.priced} PPO runs priced from finished runs of their rows" * bool(e.priced))
            + ")"
        )
    if dry_run:
        for n in plan.nodes:
            out.print(f"[bold]{n.stage}[/bold] {n.id[:12]} {n.label}")
            for line in stages.Resolved(n.cfg, n.sources).lines(only_set=True):
                out.print("  " + line, markup=False)
        return
    t0 = time.monotonic()
    _execute(plan, store, jobs, executor, address, pin)
    if not all(before.values()):
        took = time.monotonic() - t0
        _say(
            f"ran in {_minutes(took)}"
            + (f" (expected {_minutes(expected)})" if expected is not None else "")
        )
    for table in experiment.result_tables(plan, store):
        out.print(table)
    from nerfrl import page

    _say(f"page: {page.write_page(plan, store, page.default_dir(plan, store), reused=before)}")
    if out_dir is not None or plan.experiment.publish_out:
        _publish(plan, store, out_dir)


@app.command("publish")
def publish_(
    file: Annotated[Path, typer.Argument(help="Experiment file (experiments/*.toml).")],
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="[default: the file's [publish] out].")
    ] = None,
    only: OnlyOpt = None,
) -> None:
    """Publish what the store holds of an experiment, running nothing: its curve file, and the
    figures and tables of it pooled with the committed curve files the file names."""
    from nerfrl import experiment

    plan = experiment.load_plan(file, only)
    if out_dir is None and not plan.experiment.publish_out:
        raise ConfigError(f"{file} has no [publish] out; give --out DIR")
    _publish(plan, _store(), out_dir)


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def _publish(plan: Any, store: Store, out_dir: Path | None) -> None:
    """Publish the plan in `out_dir`, else where its file's [publish] out says."""
    from nerfrl import experiment

    target = out_dir or Path(plan.experiment.publish_out)
    for note in experiment.publish(plan, store, target):
        _say(note)
    _say(f"published {plan.experiment.name} in {target}")


def _execute(
    plan: Any, store: Store, jobs: int, executor: str, address: str | None, pin: bool
) -> None:
    """Run the plan with a bar of the whole plan and one line per running job: live on a
    terminal, and in a log every STATUS_SECONDS (so a log never goes a minute without a line)."""
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from nerfrl import experiment
    from nerfrl.progress import progress_bar

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with progress_bar(*columns, disable=state.quiet) as bar:
        task = bar.add_task(plan.experiment.name, total=len(plan.nodes))
        shown: dict[str, Any] = {}
        last_log = [0.0]
        printed: dict[str, int] = {}  # job -> result lines printed
        said: dict[str, str] = {}  # job -> its last line printed

        def on_done(node: experiment.Node, reused: bool) -> None:
            bar.update(task, advance=1, description=f"{node.stage} {node.label}")
            if node.id in shown:
                bar.remove_task(shown.pop(node.id))
            if not reused and not state.quiet:
                bar.console.print(
                    f"done {node.stage} {node.label} ({node.id[:12]})",
                    highlight=False,
                    markup=False,
                )

        def on_status(running: list[experiment.Job]) -> None:
            for job in running:
                text = f"  {job.node.stage} {job.node.label}: {job.last[:100]}"
                if job.node.id not in shown:
                    shown[job.node.id] = bar.add_task(text, total=None)
                bar.update(shown[job.node.id], description=text)
            if not bar.plain:
                return
            now = time.monotonic()
            for job in running:  # each result line once, as it happens
                for line in job.results[printed.get(job.node.id, 0) :]:
                    bar.console.print(f"{job.node.label}: {line}", highlight=False, markup=False)
                printed[job.node.id] = len(job.results)
            if now - last_log[0] >= 60 - experiment.STATUS_SECONDS or any(
                said.get(j.node.id) != j.last for j in running
            ):
                last_log[0] = now  # a changed line at once, the same one once a minute
                for job in running:
                    said[job.node.id] = job.last
                    bar.console.print(
                        f"running {job.node.stage} {job.node.label} ({job.status()}): "
                        f"{job.last or 'starting'}",
                        highlight=False,
                        markup=False,
                    )

        def on_failed(node: experiment.Node, why: str) -> None:
            if node.id in shown:
                bar.remove_task(shown.pop(node.id))
            bar.console.print(
                f"failed {node.stage} {node.label} ({node.id[:12]}): {why}; what needs it is "
                "skipped, the rest runs on",
                highlight=False,
                markup=False,
            )

        experiment.execute(
            plan,
            store,
            jobs=jobs,
            executor=executor,
            address=address,
            on_done=on_done,
            on_status=on_status,
            pin=pin,
            on_failed=on_failed,
        )


# ---- store commands ---------------------------------------------------------------------------
@app.command("ls")
def ls_(
    stage: Annotated[str | None, typer.Option(help="Only this stage.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """List complete artifacts."""
    store = _store()
    if stage is not None and stage not in stages.STAGES and not (store.root / stage).is_dir():
        raise ConfigError(f"unknown stage {stage!r}; valid: {', '.join(stages.STAGES)}")
    rows = [(a, a.manifest) for a in store.artifacts(stage)]
    if as_json:
        out.print_json(json.dumps([m for _, m in rows]))
        return
    table = Table(title=f"{len(rows)} artifacts in {store.root}")
    for col in ("id", "stage", "params", "created", "size"):
        table.add_column(col)
    for a, m in rows:
        table.add_row(
            a.short,
            a.stage,
            _key_params(a.stage, m),
            m.get("created", "?"),
            _human(dir_size(a.path)),
        )
    out.print(table)


def _key_params(stage: str, m: dict[str, Any]) -> str:
    try:
        keys = stages.load(stage).summary if stage in stages.STAGES else ()
    except ImportError:
        keys = ()
    params = m.get("params", {})
    keys = keys or tuple(sorted(params))[:4]
    return " ".join(f"{k}={params[k]}" for k in keys if k in params and params[k] is not None)


def _human(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


@app.command()
def show(
    id: Annotated[str, typer.Argument(help="Artifact id or unique prefix (>= 6 hex).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the manifest as JSON.")] = False,
) -> None:
    """Show an artifact's manifest and its lineage back to the dataset."""
    store = _store()
    a = store.get(id)
    m = a.manifest
    if as_json:
        out.print_json(json.dumps(m))
        return
    out.print(f"[bold]{a.stage}[/bold] {a.id}")
    out.print(f"  created {m.get('created')} on {m.get('host')}, took {m.get('wall_time_s')} s")
    out.print("  params  " + json.dumps(m.get("params", {}), sort_keys=True))
    if m.get("runtime"):
        out.print("  runtime " + json.dumps(m["runtime"], sort_keys=True))
    if m.get("metrics"):
        out.print("  metrics " + json.dumps(m["metrics"], sort_keys=True))
    out.print(f"  files   {len(m.get('files', []))}, {_human(dir_size(a.path))}")
    tree = Tree(f"{a.stage} {a.short}")
    _lineage(store, m, tree)
    out.print(tree)


def _lineage(store: Store, m: dict[str, Any], node: Tree) -> None:
    for slot, id in sorted(m.get("inputs", {}).items()):
        parent = next((a for a in store.artifacts() if a.id == id), None)
        if parent is None:
            node.add(f"{slot}: {id[:12]} [red](missing)[/red]")
            continue
        child = node.add(
            f"{slot}: {parent.stage} {parent.short} {_key_params(parent.stage, parent.manifest)}"
        )
        _lineage(store, parent.manifest, child)


@app.command()
def verify(
    id: Annotated[str | None, typer.Argument(help="Artifact to check [default: all].")] = None,
) -> None:
    """Re-hash payload files against their manifests; exit 1 on any mismatch."""
    store = _store()
    targets = [store.get(id)] if id else store.artifacts()
    bad = 0
    for a in targets:
        problems = store.verify(a)
        for p in problems:
            out.print(f"{a.stage}/{a.short}: {p}")
        bad += bool(problems)
    if bad:
        out.print(f"{bad} of {len(targets)} artifacts failed verification")
        raise typer.Exit(1)
    out.print(f"{len(targets)} artifacts verified")


@app.command()
def rm(
    id: Annotated[str, typer.Argument(help="Artifact id or unique prefix.")],
    force: Annotated[bool, typer.Option(help="Remove even if others depend on it.")] = False,
) -> None:
    """Remove an artifact (refused while other artifacts use it, unless --force)."""
    store = _store(writable=True)
    a = store.get(id)
    store.remove(a, force=force)
    out.print(f"removed {a.stage}/{a.id}")


@app.command()
def gc(
    dry_run: Annotated[bool, typer.Option(help="Only list what would go.")] = False,
    all_: Annotated[
        bool, typer.Option("--all", help="Also the work of killed resumable runs.")
    ] = False,
) -> None:
    """Remove .tmp leftovers of stages that died; a killed resumable run's work (a ppo run's
    last resume point, a collect's finished shards) stays for its next run unless --all."""
    store = _store(writable=not dry_run)
    dead = store.leftovers()
    if not all_:
        kept = [d for d in dead if d.name.endswith(RESUME_SUFFIX)]
        for d in kept:
            out.print(f"kept {d.relative_to(store.root)}: the next run of its id resumes it")
        dead = [d for d in dead if d not in kept]
    for d in dead:
        out.print(("would remove " if dry_run else "removed ") + str(d.relative_to(store.root)))
        if not dry_run:
            shutil.rmtree(d, ignore_errors=True)
    out.print(f"{len(dead)} leftovers{' (dry run)' if dry_run else ''}")


# ---- viewing results --------------------------------------------------------------------------
@app.command()
def board(
    ids: Annotated[
        list[str] | None,
        typer.Argument(help="ppo artifact ids (default: every ppo run, finished or training)."),
    ] = None,
    port: Annotated[int, typer.Option(help="TensorBoard's port.")] = 6006,
    print_only: Annotated[
        bool, typer.Option("--print", help="Print the tensorboard command instead of running it.")
    ] = False,
) -> None:
    """TensorBoard over ppo runs (SB3's rollout/ and train/ scalars, eval/ success with its 95%
    interval and return), each named `<env> <method> seed <s> <id8>`; a run still training
    shows live, from its work folder (restart the board once it is done)."""
    import shlex
    import subprocess

    from nerfrl import board as tb

    if not 1 <= port <= 65535:
        raise ConfigError(f"--port {port} is invalid; valid: 1 to 65535")
    argv = tb.command(tb.runs(_store(), ids or []), port)
    if print_only:
        print(shlex.join(argv))
        return
    _say(f"TensorBoard on http://localhost:{port} (Ctrl-C stops it)")
    try:
        code = subprocess.call([sys.executable, "-m", "tensorboard.main", *argv[1:]])
    except KeyboardInterrupt:  # the way to stop it, not an error
        code = 0
    raise typer.Exit(code)


@app.command()
def report(
    file: Annotated[Path, typer.Argument(help="Experiment file (experiments/*.toml).")],
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Folder of the page (default: <store>/pages/<experiment name>/)."
        ),
    ] = None,
) -> None:
    """Write the experiment's page from the store: index.html and the images it shows, in one
    folder with relative links only (it opens anywhere, offline); prints the page's path."""
    from nerfrl import experiment, page

    plan = experiment.load_plan(file)
    store = _store(writable=out_dir is None)
    path = page.write_page(plan, store, out_dir or page.default_dir(plan, store))
    built = sum(plan.status(store).values())
    _say(f"{built} of {len(plan.nodes)} artifacts of {plan.experiment.name} built")
    print(path)


# ---- entry point ------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """Run the CLI; user errors print one line and exit 2, without a traceback."""
    debug = "--debug" in (argv if argv is not None else sys.argv[1:]) or bool(
        os.environ.get("NERFRL_DEBUG")
    )
    try:
        app(args=argv, prog_name="nerfrl")
    except SystemExit as e:  # typer exits with the command's code (2 for usage errors)
        return e.code if isinstance(e.code, int) else int(e.code is not None)
    except UserError as e:
        if debug:
            raise
        err.print(f"error: {e}", markup=False)
        return 2
    except Exception as e:  # noqa: BLE001 - the one place that turns crashes into a line
        if debug:
            raise
        err.print(
            f"error: {type(e).__name__}: {e} (rerun with --debug for the traceback)", markup=False
        )
        return 1
    return 0


def entry() -> None:
    """Console-script entry: exit with main()'s code."""
    sys.exit(main())
