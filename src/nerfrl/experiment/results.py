"""What a plan shows when it has run: the terminal's tables, and the published study (its curve
file, the pooled figures and tables of every curve file it names) that `nerfrl run` writes."""

from __future__ import annotations

import glob
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from nerfrl.errors import ConfigError
from nerfrl.experiment import tables
from nerfrl.experiment.plan import Node, Plan
from nerfrl.plots import plot_splits
from nerfrl.stages import compare
from nerfrl.store import Artifact, Store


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
        frozen = n.inputs.get("encoder")
        method = n.method if frozen is None else f"{n.method} @{frozen.cfg.checkpoint}"
        groups.setdefault((n.env, method), []).append(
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
        if done[n.id]:
            status = "[green]reused[/green]"
        elif left := store.resume_status(n.id):
            status = f"[yellow]resumes at {left['step']:,}[/yellow]"
        else:
            status = "[yellow]to run[/yellow]"
        table.add_row(n.stage, n.id[:12], n.label, status)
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


def _built_runs(node: Node, store: Store) -> list[compare.Run]:
    """The runs of a compare node that is not built yet, as compare would read them: those of
    its ppo inputs that the store holds, with their lineage."""
    inputs: dict[str, Path] = {}
    for slot, run in node.inputs.items():
        if (a := store.find("ppo", run.id)) is not None:
            inputs[slot] = a.path
            inputs |= {f"{slot}.{k}": up.path for k, up in store.lineage(a).items()}
    return compare.load_runs(inputs) if inputs else []


def publish(plan: Plan, store: Store, out: Path) -> list[str]:
    """The study's published record in `out`: this store's runs as the curve file
    runs/<compare id>.csv (with each run's lineage; rewritten whole, so publishing again
    changes nothing; while the compare is not built, the runs built so far join the file's),
    then the figures and tables of every curve file the experiment names (`[publish] curves`,
    earlier stores' runs) pooled with it, this store's runs replacing theirs; the data files
    (representation, mask perturbation, shape splits, reports per split) with this store's
    rows, and the markdown tables and split curves drawn from them.
    -> one line per run replaced."""
    out.mkdir(parents=True, exist_ok=True)
    mine: list[Path] = []
    runs: list[compare.Run] = []
    for node in plan.compares.values():
        path = out / "runs" / f"{node.id[:12]}.csv"
        if (a := store.find("compare", node.id)) is not None:
            found = compare.read_runs(a.path / "runs.csv")
        elif built := _built_runs(node, store):
            # a study part way: the runs built so far, added to what earlier stores wrote there
            found = compare.pool([path] if path.exists() else [], built)[0]
        else:
            continue
        path.parent.mkdir(exist_ok=True)
        compare.write_runs(path, found)
        mine.append(path)
        runs += found
    # in the order the file lists them (each pattern's matches by name): later ones replace
    listed = (Path(p) for g in plan.experiment.curves for p in sorted(glob.glob(g)))
    named = list(dict.fromkeys(listed))
    written = {m.resolve() for m in mine}
    files = [p for p in named if p.resolve() not in written]
    pooled, notes = compare.pool(files, runs)
    if not pooled:
        raise ConfigError(
            f"nothing to publish in {out}: no compare of the plan is built and its curve "
            f"files ({', '.join(plan.experiment.curves) or 'none named'}) hold no runs"
        )
    cfg = next(iter(plan.compares.values())).cfg
    compare.write_runs(out / "runs.csv", pooled)
    compare.summarise(cfg, pooled, out)
    exp = plan.experiment
    files = [  # (table name, wanted, this store's rows, columns, key, markdown)
        (
            "representation",
            True,
            lambda: tables.representation_rows(plan, store, out),
            tables.REPRESENTATION,
            ("encoder",),
            tables.representation_md,
        ),
        (
            "mask-perturbation",
            bool(exp.mask_perturb),
            lambda: tables.eval_rows(plan, store, "level"),
            tables.MASKS,
            ("method", "seed", "level"),
            tables.mask_md,
        ),
        (
            "shape-splits",
            bool(exp.eval_shapes or exp.curve_shapes),
            lambda: tables.eval_rows(plan, store, "shapes"),
            tables.SPLITS,
            ("method", "seed", "shapes", "checkpoint", "step"),
            tables.splits_md,
        ),
        (
            "report-splits",
            any(n.stage == "render" and n.cfg.report for n in plan.nodes),
            lambda: tables.report_rows(plan, store),
            tables.REPORTS,
            ("encoder", "checkpoint", "shapes"),
            tables.report_md,
        ),
    ]
    rep: list[dict[str, str]] = []
    for name, wanted, rows_of, columns, key, markdown in files:
        if not wanted:
            continue
        rows = tables.pooled(out / f"{name}.csv", rows_of(), columns, key)
        if rows:
            (out / f"{name}.md").write_text(markdown(rows))
        rep = rows if name == "representation" else rep
        if name == "shape-splits" and (curves := tables.split_curves(pooled, rows)):
            plot_splits(curves, out / "curves_shapes", f"{plan.experiment.name}: shape splits")
    (out / "table.md").write_text(tables.joined_md(out / "summary.csv", rep, cfg.at_steps))
    return notes
